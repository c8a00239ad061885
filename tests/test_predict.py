"""predict (mbwpipe.predict and ``mbwpipe predict``): from rest, periodic, the state from the first samples."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from mbwpipe import BoucWenParams, simulate
from mbwpipe.cli import app
from mbwpipe.dynamics import DynamicModel, State, simulate_dynamic
from mbwpipe.errors import InputError
from mbwpipe.formats.params import save_params
from mbwpipe.formats.recording import Experiment, Recording, read_recording, write_recording
from mbwpipe.ingest import ingest
from mbwpipe.predict import predict

P = BoucWenParams(D=[[0.17, 0.01], [0.02, 0.15]], A=[[0.06, 0.0], [0.0, 0.05]], B=[[0.007, 0], [0, 0.006]],
                  Gamma=[[0.0016, 0], [0, 0.001]], inputs=("x", "y"), outputs=("x", "y"))
TS = 1 / 6400
runner = CliRunner()


def _feedback(seed: int = 0, nx: int = 8) -> DynamicModel:
    rng = np.random.default_rng(seed)
    A = np.diag(rng.uniform(-0.9, 0.9, nx))
    B, C = rng.normal(size=(nx, 2)), rng.normal(size=(2, nx))
    return DynamicModel(hysteresis=P, A=A, B_u=B, B_w=0.1 * B, C=C, D_u=np.zeros((2, 2)), D_w=np.zeros((2, 2)),
                        C_z=C, D_zu=np.zeros((2, 2)), sample_time_s=TS, inputs=("x", "y"), outputs=("x", "y"))


def _recording(model: DynamicModel, U_list, *, state: State | None = None, ts: float = TS) -> Recording:
    exps = tuple(Experiment(f"e{i}", np.arange(len(U)) * ts, U, simulate_dynamic(model, U, state=state), kind="lab")
                 for i, U in enumerate(U_list))
    return Recording(model.inputs, model.outputs, exps)


def _inputs(seed: int, n: int = 600, count: int = 2) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [np.cumsum(rng.normal(size=(n, 2)), axis=0) * 3 for _ in range(count)]


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def test_a_static_prediction_is_the_model_simulated_in_any_order_of_names():
    rng = np.random.default_rng(1)
    U = np.cumsum(rng.normal(size=(500, 2)), axis=0) * 5
    # the recording names its channels y, x: the prediction keeps its order, the model is simulated in its own
    rec = Recording(("y", "x"), ("y", "x"), (Experiment("a", np.arange(500) * 0.01, U, np.zeros((500, 2))),))
    res = predict(rec, DynamicModel.static(P))
    np.testing.assert_allclose(res.recording.experiments[0].Y, simulate(P, U[:, ::-1])[:, ::-1], rtol=0, atol=1e-12)
    assert res.recording.source == "model" and res.recording.inputs == ("y", "x")
    np.testing.assert_array_equal(res.recording.experiments[0].U, U)
    np.testing.assert_allclose(res.errors[0].rms_um, np.sqrt(np.mean(simulate(P, U[:, ::-1])[:, ::-1] ** 2, 0)))


def test_a_static_model_estimates_the_hysteresis_state_from_the_first_samples():
    model = DynamicModel.static(P)
    rec = _recording(model, _inputs(2), state=State(x=np.zeros(0), h=np.array([1.5, -0.8])))
    assert min(predict(rec, model).errors[0].rms_um) > 0.05
    res = predict(rec, model, initial_samples=50)
    assert max(max(e.rms_um) for e in res.errors) < 1e-6
    assert res.errors[0].first_sample == 50


def test_a_dynamic_model_predicts_its_own_recording_from_the_first_samples():
    model = _feedback()
    rng = np.random.default_rng(3)
    rec = _recording(model, _inputs(3), state=State(x=rng.normal(size=model.order) * 5, h=np.array([0.4, -0.3])))
    from_rest = predict(rec, model)
    estimated = predict(rec, model, initial_samples=100)
    assert min(min(e.rms_um) for e in from_rest.errors) > 1e-2
    assert max(max(e.rms_um) for e in estimated.errors) < 1e-6 * min(min(e.rms_um) for e in from_rest.errors)


def test_periodic_predicts_the_periodic_steady_state():
    model = _feedback(4)
    U = np.random.default_rng(4).normal(size=(512, 2)) * 20
    steady = simulate_dynamic(model, np.vstack([U] * 10))[-512:]
    rec = Recording(model.inputs, model.outputs, (Experiment("period", np.arange(512) * TS, U, steady),))
    assert predict(rec, model).overall_rms_um > 1e-2
    assert predict(rec, model, periodic=True).overall_rms_um < 1e-8
    assert predict(rec, model, periodic=True, initial_samples=100).overall_rms_um < 1e-8


def test_what_cannot_be_predicted_is_refused():
    model = _feedback()
    rec = _recording(model, _inputs(5, n=200))
    other = DynamicModel(**{**model.__dict__, "inputs": ("a", "y")})
    with pytest.raises(InputError, match="inputs"):
        predict(rec, other)
    with pytest.raises(InputError, match="sample time"):
        predict(_recording(model, _inputs(5, n=200), ts=1 / 6000), model)
    t = np.arange(200) * TS
    t[100] += TS / 2  # the mean interval is the model's, one sample is off
    with pytest.raises(InputError, match="non-uniform"):
        predict(Recording(model.inputs, model.outputs, (Experiment("gap", t, rec.experiments[0].U,
                                                                   rec.experiments[0].Y),)), model)
    with pytest.raises(InputError, match="leave none"):
        predict(rec, model, initial_samples=200)
    slow = DynamicModel(**{**model.__dict__, "A": np.diag(np.full(model.order, 0.999))})
    with pytest.raises(InputError, match="too short a period"):
        predict(rec, slow, periodic=True)
    # a static model takes any rate and any time base
    predict(_recording(DynamicModel.static(P), _inputs(5, n=200), ts=0.37), DynamicModel.static(P))


@pytest.fixture
def files(tmp_path):
    model = _feedback()
    rng = np.random.default_rng(6)
    rec = _recording(model, _inputs(6, n=400), state=State(x=rng.normal(size=model.order), h=np.zeros(2)))
    write_recording(tmp_path / "rec.mcap", rec)
    save_params(tmp_path / "model.json", model)
    return tmp_path, rec


def test_the_command_writes_a_recording_and_csv_files_that_ingest_again(files):
    tmp, rec = files
    res = run("predict", tmp / "rec.mcap", "--params", tmp / "model.json", "-o", tmp / "pred.mcap", "--csv",
              tmp / "csv", "--initial-samples", 100, "-q")
    assert res.exit_code == 0, res.output
    assert "RMS error over samples 100 on" in res.stdout and len(res.stdout.splitlines()) == 1
    pred = read_recording(tmp / "pred.mcap")
    assert pred.source == "model" and [e.name for e in pred.experiments] == [e.name for e in rec.experiments]
    assert pred.provenance["stage"] == "predict" and pred.provenance["initial_samples"] == 100
    assert len(pred.provenance["recording_sha256"]) == len(pred.provenance["params_sha256"]) == 64
    again = ingest(sorted((tmp / "csv").glob("*.csv")))
    assert (again.inputs, again.outputs) == (pred.inputs, pred.outputs)
    for a, p, r in zip(again.experiments, pred.experiments, rec.experiments):
        assert a.name == p.name
        for x, y in ((a.t, p.t), (a.U, p.U), (a.Y, p.Y)):  # full precision: the same numbers
            np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(p.U, r.U)
        assert np.max(np.abs(p.Y[100:] - r.Y[100:])) < 1e-6
    # the same inputs give the same bytes
    res = run("predict", tmp / "rec.mcap", "--params", tmp / "model.json", "-o", tmp / "pred2.mcap", "--csv",
              tmp / "csv2", "--initial-samples", 100, "-q")
    assert res.exit_code == 0, res.output
    assert (tmp / "pred.mcap").read_bytes() == (tmp / "pred2.mcap").read_bytes()
    for path in (tmp / "csv").glob("*.csv"):
        assert path.read_bytes() == (tmp / "csv2" / path.name).read_bytes()


@pytest.mark.parametrize("change, message", [
    ({"inputs": ("a", "y")}, "inputs"),
    ({"sample_time_s": 1 / 6000}, "sample time"),
    ({}, "leave none"),
])
def test_the_command_refuses_in_one_line_and_writes_nothing(files, change, message):
    tmp, _ = files
    if change:
        save_params(tmp / "model.json", DynamicModel(**{**_feedback().__dict__, **change}))
    res = run("predict", tmp / "rec.mcap", "--params", tmp / "model.json", "-o", tmp / "pred.mcap",
              "--csv", tmp / "csv", "--initial-samples", 100 if change else 400)
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("mbwpipe predict: error: ") and message in lines[0], res.stderr
    assert "Traceback" not in res.output
    assert not (tmp / "pred.mcap").exists() and not (tmp / "csv").exists()
