"""Identification on public measured data (``make measured``): the README's table.

Develops on two records and predicts one held-out record that nothing in
mbwpipe was tuned to (``tests/data/*/SOURCE.md`` for sources and licences):

- chandratue/SmartHysteresis ``hysteresis_v_150_1hz`` (one actuator, 150 V);
- yan9a/DiscreteBacklashOperator P-885.91, ``p885_model_1hz_3v6pp``
  (0-3.6 V unipolar); held out: ``p885_test_1hz_varamp`` of the same device,
  predicted from h = 0 with its start-up segment (before the first turning
  point, as in diagnose) left out and its offset removed.

Each record is identified with the default initial state (``auto``, which
decides on the training record alone) and with each of ``rest``, ``fit``
and ``zero``; the last line gives the default's held-out error over the
best of the three.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from mbwpipe.errors import IdentificationError
from mbwpipe.identify import IdentifyOptions, identify
from mbwpipe.ingest import ingest
from mbwpipe.model import simulate
from mbwpipe.paths import turning_points

DATA = Path(__file__).resolve().parents[1] / "tests" / "data"


def _params_text(res) -> str:
    se = res.fit["parameter_errors"]["standard_errors"]
    p = res.params
    parts = []
    for f, unit in (("D", "µm/V"), ("A", "µm/V"), ("B", "1/V"), ("Gamma", "1/V")):
        v, e = float(getattr(p, f)[0, 0]), se[f][0][0]
        parts.append(f"{f} = {v:.5g} ± {e:.2g} {unit}" if e is not None else f"{f} = {v:.5g} {unit}")
    h0 = next(iter(res.initial_states.values()), [0.0])[0]
    return ", ".join(parts) + f", h0 = {h0:.3g} µm"


def main() -> None:
    cases = [(name, path, initial) for name, path in (
        ("SmartHysteresis 150 V", DATA / "smarthysteresis" / "hysteresis_v_150_1hz.csv"),
        ("P-885 0-3.6 V", DATA / "p885" / "p885_model_1hz_3v6pp.csv")) for initial in ("auto", "rest", "fit", "zero")]
    identify(ingest([cases[0][1]]), IdentifyOptions(initial_state="fit"))  # the kernels compiled before any timing
    held_out = {}
    for name, path, initial in cases:
        rec = ingest([path])
        t0 = time.perf_counter()
        try:
            res = identify(rec, IdentifyOptions(initial_state=initial))
        except IdentificationError as exc:
            print(f"{name}, initial state {initial}: refused ({str(exc)[:100]}...)", flush=True)
            continue
        dt = time.perf_counter() - t0
        (key, tr), = res.fit["transfers"].items()
        choice = res.stages[0].get("initial_state_choice")
        chosen = f" (chose {choice['chosen']}: {choice['reason'][:90]})" if choice else ""
        print(f"{name}, initial state {initial}{chosen}: {key} in-sample RMS {tr['rms_um']:.3f} µm = "
              f"{tr['rms_pct']:.2f} % of range, explained {tr['explained']:.5f}, {dt:.1f} s", flush=True)
        print(f"  {_params_text(res)}")
        for warning in res.fit["warnings"]:
            print(f"  warning: {warning}")
        if name.startswith("P-885"):
            e = ingest([DATA / "p885" / "p885_test_1hz_varamp.csv"]).experiments[0]
            start = int(turning_points(e.U[:, 0], threshold=0.05 * float(np.ptp(e.U)))[0])
            r = (e.Y - simulate(res.params, e.U))[start:, 0]
            r -= r.mean()
            rms = float(np.sqrt(np.mean(r**2)))
            print(f"  held out p885_test_1hz_varamp: RMS {rms:.3f} µm = {100 * rms / np.ptp(e.Y[start:]):.2f} % of "
                  f"range (from sample {start}, h = 0 at the first sample)")
            held_out[initial] = rms
    if held_out:
        best = min(v for k, v in held_out.items() if k != "auto")
        print(f"P-885 held out: the default (auto) {held_out['auto']:.3f} µm, {held_out['auto'] / best:.3f} times the "
              f"best of rest, fit and zero ({best:.3f} µm)")


if __name__ == "__main__":
    main()
