"""The fine steering mirror benchmark end to end (``make fsm``): ingest, identify, predict, score.

    python benchmarks/fsm.py [--data DIR] [--out DIR] [--identify-args "--order 20 --max-seconds 300"]
                             [--model MODEL.json]

The data: ``--data``, else ``$FSM_DATA``, else ``../shared/data/fsm-benchmark`` beside the repository (the
benchmark's twelve ``.npy`` files, CC BY 4.0: M. Floren, L. Peri, J. De Maeyer, W. De Munter, D. Vandepitte,
J.-P. Noël, "Data-driven state-space identification and nonlinearity assessment of the CubeSpec Fine Steering
Mirror", ISMA-USD 2024, pp. 2042-2052; repository merijnfloren/fsm-benchmark-data, nonlinearbenchmark.org).

The stages run as a user runs them, ``python -m mbwpipe ...`` in a new process each, their files in ``--out``
(default ``recordings/fsm/``):

1. ``ingest``: the training arrays of the three amplitudes as ``train.mcap`` (18 experiments, one per realisation,
   its two periods back to back), the test arrays as ``test.mcap`` (18 experiments, one per period);
2. ``identify train.mcap -o model.json`` with identify's defaults (one model for every amplitude);
3. ``predict test.mcap --params model.json -o pred.mcap --periodic --initial-samples 100``;
4. the benchmark's figure per amplitude, computed here from ``pred.mcap`` and ``test.mcap``: the RMS error over
   samples 100 onwards of each period, per output, averaged over the periods and realisations, then over the
   outputs, in µm; beside it the noise floor of the test data (no model: the two measured periods of a test
   realisation differ by the noise alone, RMS(y_p1 - y_p2) / sqrt(2)).

The protocol's rule: every decision on the training data; the test files are read once, at the end (ingest
converts them, predict and the scoring read them). The table, the figures, the stage times, the versions and
the SHA-256 of every ``.npy`` read go to ``fsm.md`` and ``fsm.json`` in the output folder.

``--identify-args`` passes options to identify (development only: the row then names them); ``--model`` scores
an existing model of the training data instead of identifying one.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import re
import shlex
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import mbwpipe
from mbwpipe.formats.params import read_params_file
from mbwpipe.formats.recording import Recording, read_recording

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DATA = ROOT.parent / "shared" / "data" / "fsm-benchmark"
DEFAULT_OUT = ROOT / "recordings" / "fsm"
AMPLITUDES = ("100mV", "200mV", "300mV")
SAMPLE_RATE_HZ = 6400.0
INITIAL_SAMPLES = 100  # the protocol: the first n measured output samples initialise the state, scored from n on

# Test RMS error, µm, per amplitude (100, 200, 300 mV): the benchmark repository's baseline_results
# (analyze_models.ipynb) in merijnfloren/fsm-benchmark-data, commit 539a12fef384b086a8562b500498b2fa3899ef70;
# M. Floren, "Baseline models for the Fine Steering Mirror benchmark dataset", Zenodo, v2026.04.15,
# doi:10.5281/zenodo.19591136.
BASELINES = (
    ("linear state space, order 28, fitted at each amplitude separately", (0.1142, 0.2161, 0.2277)),
    ("one linear state space, order 28, all amplitudes", (0.2523, 0.1790, 0.6575)),
    ("one NL-LFR (state space with a neural network in feedback), all amplitudes", (0.0866, 0.1309, 0.1686)),
)
BASELINE_CITATION = ("M. Floren, \"Baseline models for the Fine Steering Mirror benchmark dataset\", Zenodo, "
                     "v2026.04.15, doi:10.5281/zenodo.19591136 (baseline_results/analyze_models.ipynb of "
                     "merijnfloren/fsm-benchmark-data)")
DATA_CITATION = ("M. Floren, L. Peri, J. De Maeyer, W. De Munter, D. Vandepitte, J.-P. Noël, \"Data-driven "
                 "state-space identification and nonlinearity assessment of the CubeSpec Fine Steering Mirror\", "
                 "ISMA-USD 2024, pp. 2042-2052; data CC BY 4.0")

_AMPLITUDE = re.compile(r"^(?P<amp>\d+mV)_")
_TEST_PERIOD = re.compile(r"^(?P<amp>\d+mV)_test_r(?P<r>\d+)_p(?P<p>\d+)$")
_PREDICT_OVERALL = re.compile(r"over the outputs (?P<v>[-+0-9.eE]+) µm")


@dataclass(frozen=True)
class Stage:
    """One stage's command and what it took: wall time in s with the process start, its standard output."""

    name: str
    argv: tuple[str, ...]
    seconds: float
    stdout: str


def data_dir(arg: str | None = None) -> Path:
    """The benchmark's folder: ``arg``, else ``$FSM_DATA``, else ``../shared/data/fsm-benchmark`` beside the repository."""
    value = arg or os.environ.get("FSM_DATA")
    return Path(value).resolve() if value else DEFAULT_DATA.resolve()


def array_files(data: Path, split: str, amplitudes: Sequence[str] = AMPLITUDES) -> list[tuple[Path, Path]]:
    """The (inputs, outputs) ``.npy`` pairs of one split (``train`` or ``test``), in the order of ``amplitudes``."""
    return [(data / f"u_{amp}_{split}.npy", data / f"y_{amp}_{split}.npy") for amp in amplitudes]


def ingest_argv(data: Path, split: str, output: Path, amplitudes: Sequence[str] = AMPLITUDES) -> list[str]:
    """The ingest command of one split: training realisations whole, test periods one experiment each."""
    argv = ["ingest", "--sample-rate", f"{SAMPLE_RATE_HZ:g}", "--output-unit", "m",
            "--split", "realisation" if split == "train" else "period", "-o", str(output)]
    for u, y in array_files(data, split, amplitudes):
        argv += ["--arrays", f"{u},{y}"]
    return argv


def run_stage(name: str, argv: Sequence[str]) -> Stage:
    """Run ``python -m mbwpipe ARGV`` in a new process (this interpreter, this package), timed.

    Its progress (standard error) shows as it runs; its standard output is printed when it ends. A failure
    ends the benchmark with the stage's exit code.
    """
    env = dict(os.environ)
    package_root = str(Path(mbwpipe.__file__).resolve().parents[1])
    env["PYTHONPATH"] = os.pathsep.join([package_root] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    cmd = [sys.executable, "-m", "mbwpipe", *argv]
    print(f"== {name}: mbwpipe {shlex.join(argv)}", flush=True)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, stdout=subprocess.PIPE, text=True)
    seconds = time.perf_counter() - t0
    sys.stdout.write(proc.stdout)
    if proc.returncode != 0:
        raise SystemExit(f"fsm: {name} failed (exit {proc.returncode})")
    print(f"   {name}: {seconds:.1f} s", flush=True)
    return Stage(name, tuple(argv), seconds, proc.stdout)


def amplitude(experiment: str) -> str:
    """The amplitude an experiment's name starts with: ``100mV_test_r1_p2`` -> ``100mV``."""
    m = _AMPLITUDE.match(experiment)
    if m is None:
        raise ValueError(f"{experiment}: not an experiment of the benchmark (no <amplitude>mV_ prefix)")
    return m["amp"]


def _rms(e: np.ndarray) -> np.ndarray:
    """RMS over axis 0 (samples), per output."""
    return np.sqrt(np.mean(e**2, axis=0))


def score(test: Recording, pred: Recording, *, initial_samples: int = INITIAL_SAMPLES) -> dict[str, float]:
    """The benchmark's figure per amplitude, µm.

    Per experiment (one period of a test realisation), the RMS of measured minus predicted output over the
    samples from ``initial_samples`` on, per output; averaged over the amplitude's experiments (its periods and
    realisations), then over the outputs.
    """
    if tuple(pred.outputs) != tuple(test.outputs):
        raise ValueError(f"outputs differ: prediction {pred.outputs}, test {test.outputs}")
    predicted = {e.name: e for e in pred.experiments}
    per: dict[str, list[np.ndarray]] = {}
    for e in test.experiments:
        if e.name not in predicted:
            raise ValueError(f"{e.name}: not in the prediction")
        yp = predicted[e.name].Y
        if yp.shape != e.Y.shape:
            raise ValueError(f"{e.name}: predicted {yp.shape}, measured {e.Y.shape}")
        per.setdefault(amplitude(e.name), []).append(_rms((e.Y - yp)[initial_samples:]))
    return {amp: float(np.mean(v, axis=0).mean()) for amp, v in per.items()}


def noise_floor(test: Recording, *, initial_samples: int = INITIAL_SAMPLES) -> dict[str, float]:
    """The noise floor per amplitude, µm, from the measured test outputs alone (no model).

    The two periods of a test realisation have the same input in steady state: they differ by the noise, of
    twice its variance. Per realisation and output RMS(y_p1 - y_p2) / sqrt(2) over the scored samples (from
    ``initial_samples`` on), averaged over the realisations, then over the outputs.
    """
    periods: dict[tuple[str, str], dict[str, np.ndarray]] = {}
    for e in test.experiments:
        m = _TEST_PERIOD.match(e.name)
        if m is None:
            raise ValueError(f"{e.name}: not a test period of the benchmark (<amp>_test_r<r>_p<p>)")
        periods.setdefault((m["amp"], m["r"]), {})[m["p"]] = e.Y
    per: dict[str, list[np.ndarray]] = {}
    for (amp, r), ys in sorted(periods.items()):
        if set(ys) != {"1", "2"}:
            raise ValueError(f"{amp} realisation {r}: periods {sorted(ys)}, not 1 and 2")
        per.setdefault(amp, []).append(_rms((ys["1"] - ys["2"])[initial_samples:]) / np.sqrt(2.0))
    return {amp: float(np.mean(v, axis=0).mean()) for amp, v in per.items()}


def markdown_table(rows: Sequence[tuple[str, Sequence[float | None]]],
                   amplitudes: Sequence[str] = AMPLITUDES) -> str:
    """A markdown table, one row per model, its test RMS error per amplitude in µm (4 decimals; None: blank)."""
    heads = [a.replace("mV", " mV") for a in amplitudes]
    lines = ["| model | " + " | ".join(heads) + " |", "|---|" + "---:|" * len(heads)]
    for name, values in rows:
        cells = ["" if v is None else f"{v:.4f}" for v in values]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def sha256(path: Path) -> str:
    """The SHA-256 of a file, hex."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _versions() -> dict[str, str | None]:
    import scipy

    try:
        commit = subprocess.run(["git", "-C", str(ROOT), "describe", "--always", "--dirty"], capture_output=True,
                                text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = None
    return {"mbwpipe": mbwpipe.__version__, "git": commit, "python": platform.python_version(),
            "numpy": np.__version__, "scipy": scipy.__version__}


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)


def _last_place(printed: float) -> float:
    """Half a unit in the 4th significant digit of a figure printed with ``:.4g`` (and a little for the binary)."""
    return float(0.5 * 10.0 ** (np.floor(np.log10(max(abs(printed), 1e-300))) - 3) * (1 + 1e-9))


def _row_name(structure: str, order: int, extra: Sequence[str], model_arg: Path | None) -> str:
    how = (f"model {model_arg.name}" if model_arg is not None
           else f"identify {shlex.join(extra)}" if extra else "identify defaults")
    return f"mbwpipe {structure} order {order} ({how}), all amplitudes"


def main(argv: Sequence[str] | None = None) -> dict:
    """Run the benchmark; print and write the table; return what ``fsm.json`` holds."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", help="the benchmark's .npy folder (default $FSM_DATA, else "
                                   "../shared/data/fsm-benchmark beside the repository)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder (default recordings/fsm)")
    ap.add_argument("--identify-args", default="", help="extra identify options, one string (development)")
    ap.add_argument("--model", type=Path, help="score this model of the training data instead of identifying one")
    args = ap.parse_args(argv)

    data = data_dir(args.data)
    files = [p for split in ("train", "test") for pair in array_files(data, split) for p in pair]
    missing = [p.name for p in files if not p.is_file()]
    if missing:
        raise SystemExit(f"fsm: {data}: missing {', '.join(missing)} (set FSM_DATA to the benchmark's folder)")
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    train, test, model, pred = (out / n for n in ("train.mcap", "test.mcap", "model.json", "pred.mcap"))
    extra = shlex.split(args.identify_args)
    t_start = time.perf_counter()

    stages = [run_stage("ingest train", ingest_argv(data, "train", train))]
    if args.model is None:
        stages.append(run_stage("identify", ["identify", str(train), "-o", str(model), *extra]))
    else:
        model = args.model.resolve()
    # the test data from here on, once: converted, predicted, scored
    stages.append(run_stage("ingest test", ingest_argv(data, "test", test)))
    stages.append(run_stage("predict", ["predict", str(test), "--params", str(model), "-o", str(pred),
                                        "--periodic", "--initial-samples", str(INITIAL_SAMPLES)]))
    t0 = time.perf_counter()
    test_rec, pred_rec = read_recording(test), read_recording(pred)
    figures = score(test_rec, pred_rec)
    floor = noise_floor(test_rec)
    scoring_s = time.perf_counter() - t0
    total_s = time.perf_counter() - t_start

    dyn = read_params_file(model).model
    structure, order = dyn.structure, int(dyn.order)
    m = _PREDICT_OVERALL.search(stages[-1].stdout)
    printed = float(m["v"]) if m else None
    ours_overall = float(np.mean([figures[a] for a in AMPLITUDES]))  # equal experiments per amplitude
    agrees = bool(printed is not None and abs(printed - ours_overall) <= _last_place(printed))
    ours = _row_name(structure, order, extra, args.model)
    table = markdown_table([*BASELINES, (ours, [figures[a] for a in AMPLITUDES]),
                            ("noise floor of the test data (no model)", [floor[a] for a in AMPLITUDES])])
    times = {s.name: round(s.seconds, 2) for s in stages} | {"scoring": round(scoring_s, 2),
                                                             "total": round(total_s, 2)}
    check = (f"predict printed {printed:.4g} µm over all experiments and outputs, the scoring here "
             f"{ours_overall:.4g} µm: {'agree' if agrees else 'DISAGREE'}" if printed is not None
             else "predict printed no overall figure")
    times_txt = ", ".join(f"{k} {v:.1f} s" for k, v in times.items())

    md = "\n".join([
        "# The fine steering mirror benchmark (`make fsm`)", "",
        f"Test RMS error, µm, per amplitude (the benchmark's protocol: state from the first {INITIAL_SAMPLES} "
        f"measured samples of each test period, scored from sample {INITIAL_SAMPLES} on, per output, averaged over "
        "periods, realisations and outputs).", "",
        table, "",
        f"Model: `{model.name}`, {structure}, order {order}. Cross-check: {check}.", "",
        f"Times (wall clock, with each process's start): {times_txt}.", "",
        f"Data: {data} ({DATA_CITATION}). Baselines: {BASELINE_CITATION}.", ""])
    result = {
        "benchmark": "fsm", "protocol": {"initial_samples": INITIAL_SAMPLES, "unit": "um",
                                         "figure": "RMS from sample n of each test period, per output, mean over "
                                                   "periods and realisations, then over outputs"},
        "figures_um": figures, "noise_floor_um": floor,
        "baselines_um": {name: dict(zip(AMPLITUDES, v)) for name, v in BASELINES},
        "model": {"file": str(model), "structure": structure, "order": order, "sha256": sha256(model),
                  "identify_args": extra, "given": args.model is not None},
        "predict_printed_um": printed, "scored_overall_um": ours_overall, "cross_check_agrees": agrees,
        "seconds": times, "commands": {s.name: ["mbwpipe", *s.argv] for s in stages},
        "versions": _versions(), "data": {"folder": str(data), "sha256": {p.name: sha256(p) for p in files}},
        "citations": {"data": DATA_CITATION, "baselines": BASELINE_CITATION},
    }
    text = json.dumps(result, indent=2, ensure_ascii=False) + "\n"
    _write_atomic(out / "fsm.md", md)
    _write_atomic(out / "fsm.json", text)
    print()
    print(table)
    print(f"\n{check}\ntimes: {times_txt}\n{out / 'fsm.md'}, {out / 'fsm.json'}")
    if printed is not None and not agrees:
        raise SystemExit("fsm: the scoring disagrees with predict's own figure")
    return result


if __name__ == "__main__":
    main()
