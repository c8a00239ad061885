"""identify with linear dynamics: the structure chosen from periodic multisines, the parameter file, predict."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from mbwpipe import _dynfit as df
from mbwpipe.cli import app
from mbwpipe.formats.params import read_params_file
from mbwpipe.formats.recording import read_recording

EXAMPLES = Path(__file__).resolve().parents[1] / "docs" / "examples"
pytestmark = pytest.mark.xdist_group("dynamic-identify")


@pytest.fixture(scope="module")
def mode_recording(tmp_path_factory) -> Path:
    """The one-axis rig with a 1 kHz mode behind its hysteresis (a cascade), its orthogonal multisines."""
    d = tmp_path_factory.mktemp("mode")
    shutil.copy(EXAMPLES / "one_axis_mode.toml", d)
    res = CliRunner().invoke(app, ["characterize", "--rig", str(d / "one_axis_mode.toml"), "--suite",
                                   "orthogonal_multisine", "-q", "-o", str(d / "ms.mcap")])
    assert res.exit_code == 0, res.output
    return d / "ms.mcap"


def test_auto_finds_the_static_model_short_and_identifies_dynamics(mode_recording, tmp_path) -> None:
    out = tmp_path / "p.json"
    res = CliRunner().invoke(app, ["identify", str(mode_recording), "-o", str(out), "--order", "2", "-q"])
    assert res.exit_code == 0, res.output
    doc = read_params_file(out)
    assert doc.dynamics is not None and doc.model.order == 2
    body = json.loads(out.read_text())
    assert body["version"] == 2 and body["provenance"]["stages"][0]["why"].startswith("the static model explains")
    explained = doc.fit["outputs"]["x"]
    assert explained > 0.99
    # the rig is a cascade: the cascade predicts the held-out records better than the feedback structure
    val = body["provenance"]["stages"][0]["validation_um"]
    assert doc.structure == "cascade" and np.mean(list(val["cascade"].values())) < np.mean(list(val["feedback"].values()))


def test_a_static_structure_is_refused_nothing_but_forced_static(mode_recording, tmp_path) -> None:
    out = tmp_path / "s.json"
    res = CliRunner().invoke(app, ["identify", str(mode_recording), "-o", str(out), "--structure", "static", "-q"])
    assert res.exit_code == 0, res.output
    assert read_params_file(out).dynamics is None and "warning" in res.output


def test_dynamic_structures_need_periodic_experiments(tmp_path) -> None:
    shutil.copy(EXAMPLES / "one_axis.toml", tmp_path)
    runner = CliRunner()
    assert runner.invoke(app, ["characterize", "--rig", str(tmp_path / "one_axis.toml"), "--suite", "paper", "-q",
                               "-o", str(tmp_path / "r.mcap")]).exit_code == 0
    res = runner.invoke(app, ["identify", str(tmp_path / "r.mcap"), "-o", str(tmp_path / "p.json"), "--structure",
                              "feedback"])
    assert res.exit_code == 4 and "periodic multisines" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "p.json").exists()


def test_steady_periods_drop_a_transient_first_period() -> None:
    rng = np.random.default_rng(0)
    steady = rng.normal(size=(64, 2))
    Y = np.stack([steady + 0.5, steady + 1e-3 * rng.normal(size=(64, 2)), steady])
    U = np.stack([steady] * 3)
    assert df.steady_periods(df.Periodic("a", U, Y)).Y.shape[0] == 2
    assert df.steady_periods(df.Periodic("b", U, np.stack([steady, steady + 1e-3, steady]))).Y.shape[0] == 3


def test_levels_group_by_input_rms() -> None:
    rng = np.random.default_rng(1)
    recs = [df.Periodic(f"r{i}", a * rng.normal(size=(2, 32, 1)), rng.normal(size=(2, 32, 1)))
            for i, a in enumerate([1.0, 3.0, 1.02, 3.1, 9.0])]
    assert [[r.name for r in g] for g in df.group_levels(recs)] == [["r0", "r2"], ["r1", "r3"], ["r4"]]


def test_predict_reproduces_the_identified_models_figures(mode_recording, tmp_path) -> None:
    runner = CliRunner()
    assert runner.invoke(app, ["identify", str(mode_recording), "-o", str(tmp_path / "p.json"), "--order", "2",
                               "--structure", "cascade", "-q"]).exit_code == 0
    res = runner.invoke(app, ["predict", str(mode_recording), "--params", str(tmp_path / "p.json"), "-o",
                              str(tmp_path / "pred.mcap"), "--initial-samples", "100"])
    assert res.exit_code == 0, res.output
    pred, rec = read_recording(tmp_path / "pred.mcap"), read_recording(mode_recording)
    for e, p in zip(rec.experiments, pred.experiments):
        assert np.sqrt(np.mean((e.Y[100:] - p.Y[100:]) ** 2)) < 0.1 * np.std(e.Y)


FEEDBACK_RIG = '''\
format = "mbwpipe.rig"
version = 1
name = "one-axis-feedback"
seed = 2015
sample_rate_hz = 10000.0
inputs = ["x"]
outputs = ["x"]

[amplifier]
limit_v = 250.0

[model]                    # the hysteresis of the mode's displacement, in its stiffness
D = [[0.02]]
A = [[0.02]]
B = [[0.5]]
Gamma = [[0.1]]

[dynamics]                 # the 1 kHz mode of one_axis_mode.toml, driven by the voltage and by the hysteresis
A = [[0.8129286046, 0.5697027444], [-0.5697027444, 0.7559583301]]
B_u = [[0.0311785659], [0.0949504574]]
B_w = [[0.1870713954], [0.5697027444]]
C = [[1.0, 0.0]]
C_z = [[1.0, 0.0]]
D_zu = [[0.0]]
hysteresis_inputs = ["z1"]
hysteresis_outputs = ["w1"]
'''


@pytest.mark.slow
def test_a_hysteresis_inside_the_loop_is_identified_as_feedback(tmp_path) -> None:
    """The mode's resonance moves with the amplitude: the cascade cannot follow, the feedback structure can."""
    (tmp_path / "fb.toml").write_text(FEEDBACK_RIG)
    runner = CliRunner()
    res = runner.invoke(app, ["characterize", "--rig", str(tmp_path / "fb.toml"), "--suite", "orthogonal_multisine",
                              "-q", "-o", str(tmp_path / "ms.mcap")])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["identify", str(tmp_path / "ms.mcap"), "-o", str(tmp_path / "p.json"), "--order", "2",
                              "-q"])
    assert res.exit_code == 0, res.output
    doc = read_params_file(tmp_path / "p.json")
    val = json.loads((tmp_path / "p.json").read_text())["provenance"]["stages"][0]["validation_um"]
    assert doc.structure == "feedback"
    assert all(val["feedback"][level] < val["cascade"][level] for level in ("20", "40"))
    rec = read_recording(tmp_path / "ms.mcap")
    for level, err in val["feedback"].items():  # each level predicted within 2 % of its output's spread
        assert err < 0.02 * min(float(np.std(e.Y)) for e in rec.experiments if e.name.startswith(f"ms_{level}_"))
