"""benchmarks/fsm.py (``make fsm``): its ingest commands on the committed subset, the noise floor, the scoring, the table.

The full run (identify on the whole training set) is a benchmark, not a test; the committed subset
(``tests/data/fsm/``: realisation 1 of the 100 mV training and test arrays) is too small to identify from.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from mbwpipe.formats.params import save_params
from mbwpipe.formats.recording import Recording, read_recording
from mbwpipe.model import BoucWenParams

ROOT = Path(__file__).resolve().parents[1]
SUBSET = ROOT / "tests" / "data" / "fsm"

_spec = importlib.util.spec_from_file_location("fsm_benchmark", ROOT / "benchmarks" / "fsm.py")
assert _spec is not None and _spec.loader is not None
fsm = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = fsm  # dataclasses look their module up there
_spec.loader.exec_module(fsm)


@pytest.fixture(scope="module")
def ingested(tmp_path_factory) -> tuple[Recording, Recording]:
    """The subset ingested by the script's own commands (new processes, as make fsm runs them)."""
    out = tmp_path_factory.mktemp("fsm")
    fsm.run_stage("ingest train", fsm.ingest_argv(SUBSET, "train", out / "train.mcap", ["100mV"]))
    fsm.run_stage("ingest test", fsm.ingest_argv(SUBSET, "test", out / "test.mcap", ["100mV"]))
    return read_recording(out / "train.mcap"), read_recording(out / "test.mcap")


def _with_outputs(rec: Recording, f) -> Recording:
    """The recording with each experiment's outputs replaced by f(experiment)."""
    return dataclasses.replace(rec, experiments=tuple(dataclasses.replace(e, Y=f(e)) for e in rec.experiments),
                               source="model")


def test_ingest_commands_give_the_protocols_experiments_in_micrometres(ingested):
    train, test = ingested
    assert [e.name for e in train.experiments] == ["100mV_train_r1"]
    assert [e.name for e in test.experiments] == ["100mV_test_r1_p1", "100mV_test_r1_p2"]
    assert train.experiments[0].Y.shape == (16384, 3) and train.experiments[0].period_samples == 8192
    y = np.load(SUBSET / "y_100mV_test.npy")  # (8192, 3, 1, 2), m
    for p, e in enumerate(test.experiments):
        assert e.Y.shape == (8192, 3) and e.period_samples == 8192
        np.testing.assert_allclose(e.Y, 1e6 * y[:, :, 0, p], rtol=1e-12)
        assert e.t[1] - e.t[0] == pytest.approx(1 / 6400)


def test_noise_floor_is_the_difference_of_the_two_measured_periods(ingested):
    _, test = ingested
    y = 1e6 * np.load(SUBSET / "y_100mV_test.npy")[:, :, 0, :]
    d = (y[:, :, 0] - y[:, :, 1])[100:]
    expected = float(np.mean(np.sqrt(np.mean(d**2, axis=0)) / np.sqrt(2)))
    floor = fsm.noise_floor(test)
    assert set(floor) == {"100mV"}
    assert floor["100mV"] == pytest.approx(expected, rel=1e-12)
    assert 0.005 < floor["100mV"] < 0.03  # the benchmark's data: about 0.013 µm at 100 mV


def test_scoring_of_known_predictions(ingested):
    _, test = ingested
    assert fsm.score(test, _with_outputs(test, lambda e: e.Y)) == {"100mV": 0.0}
    assert fsm.score(test, _with_outputs(test, lambda e: e.Y + 1.0))["100mV"] == pytest.approx(1.0, rel=1e-12)
    # per output 1, 2 and 3 µm: averaged over the outputs
    assert fsm.score(test, _with_outputs(test, lambda e: e.Y + [1.0, 2.0, 3.0]))["100mV"] == pytest.approx(2.0)

    def wrong_start(e):  # the first 100 samples (the state's initialisation) are not scored
        Y = e.Y.copy()
        Y[:100] += 50.0
        return Y

    assert fsm.score(test, _with_outputs(test, wrong_start)) == {"100mV": 0.0}

    def one_period_off(e):  # averaged over the periods: 2 µm on one of two periods scores 1
        return e.Y + (2.0 if e.name.endswith("_p2") else 0.0)

    assert fsm.score(test, _with_outputs(test, one_period_off))["100mV"] == pytest.approx(1.0)
    short = dataclasses.replace(test, experiments=test.experiments[:1])
    with pytest.raises(ValueError, match="not in the prediction"):
        fsm.score(test, short)


def test_amplitude_from_the_experiment_name():
    assert fsm.amplitude("100mV_test_r1_p2") == "100mV"
    assert fsm.amplitude("300mV_train_r6") == "300mV"
    with pytest.raises(ValueError, match="no <amplitude>mV_ prefix"):
        fsm.amplitude("ms_0.1_r1")


def test_table_has_the_baselines_and_our_row():
    rows = [*fsm.BASELINES, ("mbwpipe cascade order 8 (identify defaults), all amplitudes", [0.1, 0.25, None])]
    text = fsm.markdown_table(rows)
    lines = text.splitlines()
    assert lines[0] == "| model | 100 mV | 200 mV | 300 mV |"
    assert lines[1] == "|---|---:|---:|---:|"
    assert lines[2] == "| linear state space, order 28, fitted at each amplitude separately | 0.1142 | 0.2161 | 0.2277 |"
    assert lines[4] == ("| one NL-LFR (state space with a neural network in feedback), all amplitudes | 0.0866 | 0.1309 "
                        "| 0.1686 |")
    assert lines[-1] == "| mbwpipe cascade order 8 (identify defaults), all amplitudes | 0.1000 | 0.2500 |  |"


def test_data_folder(monkeypatch, tmp_path):
    monkeypatch.delenv("FSM_DATA", raising=False)
    assert fsm.data_dir() == (ROOT.parent / "shared" / "data" / "fsm-benchmark").resolve()
    monkeypatch.setenv("FSM_DATA", str(tmp_path))
    assert fsm.data_dir() == tmp_path.resolve()
    assert fsm.data_dir(str(SUBSET)) == SUBSET.resolve()


def test_predict_figure_cross_check_tolerance():
    assert fsm._last_place(0.1234) == pytest.approx(5e-5)
    assert abs(0.12345 - 0.1235) <= fsm._last_place(0.1235)
    assert abs(0.1237 - 0.1235) > fsm._last_place(0.1235)


def test_main_scores_a_given_model_end_to_end(tmp_path, capsys):
    # a data folder with the subset standing for every amplitude, and a static 3x3 model of no particular fit
    # (any sample rate will do for it): the script's stages, scoring, cross-check against predict and its files
    data = tmp_path / "data"
    data.mkdir()
    for amp in fsm.AMPLITUDES:
        for name in ("u_{}_train", "y_{}_train", "u_{}_test", "y_{}_test"):
            (data / (name.format(amp) + ".npy")).symlink_to(SUBSET / (name.format("100mV") + ".npy"))
    model = tmp_path / "static.json"
    save_params(model, BoucWenParams(D=0.5 * np.eye(3), A=0.1 * np.eye(3), B=0.5 * np.ones((3, 3)),
                                     Gamma=0.1 * np.ones((3, 3))))
    res = fsm.main(["--data", str(data), "--out", str(tmp_path / "out"), "--model", str(model)])
    assert res["cross_check_agrees"] and res["predict_printed_um"] is not None
    assert set(res["figures_um"]) == set(fsm.AMPLITUDES)
    f = res["figures_um"]["100mV"]
    assert f > 0.01 and f == res["figures_um"]["300mV"]  # the same data at every "amplitude"
    assert res["model"] | {"file": None, "sha256": None} == {"file": None, "structure": "static", "order": 0,
                                                             "sha256": None, "identify_args": [], "given": True}
    assert res["data"]["sha256"]["y_100mV_test.npy"] == fsm.sha256(SUBSET / "y_100mV_test.npy")
    assert len(res["data"]["sha256"]) == 12 and "identify" not in res["seconds"]
    written = json.loads((tmp_path / "out" / "fsm.json").read_text(encoding="utf-8"))
    assert written["figures_um"] == res["figures_um"]
    md = (tmp_path / "out" / "fsm.md").read_text(encoding="utf-8")
    assert f"| mbwpipe static order 0 (model static.json), all amplitudes | {f:.4f} | {f:.4f} | {f:.4f} |" in md
    assert "| one linear state space, order 28, all amplitudes | 0.2523 | 0.1790 | 0.6575 |" in capsys.readouterr().out
