"""The dynamic model (mbwpipe.dynamics): the static case, the cascade, continuations, periodic states."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from mbwpipe import BoucWenParams, simulate
from mbwpipe.dynamics import DynamicModel, State, estimate_state, periodic_state, simulate_dynamic
from mbwpipe.errors import InputError

P = BoucWenParams(D=[[0.17, 0.01], [0.02, 0.15]], A=[[0.06, 0.0], [0.0, 0.05]], B=[[0.007, 0], [0, 0.006]],
                  Gamma=[[0.0016, 0], [0, 0.001]])


def _linear(rng: np.random.Generator, nx: int = 12) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    A = np.diag(rng.uniform(-0.9, 0.9, nx))
    return A, rng.normal(size=(nx, 2)), rng.normal(size=(2, nx))


def _cascade(rng: np.random.Generator) -> DynamicModel:
    A, Bw, C = _linear(rng)
    nx = A.shape[0]
    return DynamicModel(hysteresis=P, A=A, B_u=np.zeros((nx, 2)), B_w=Bw, C=C, D_u=np.zeros((2, 2)), D_w=np.eye(2),
                        C_z=np.zeros((2, nx)), D_zu=np.eye(2), sample_time_s=1 / 6400)


def _feedback(rng: np.random.Generator) -> DynamicModel:
    A, B, C = _linear(rng)
    return DynamicModel(hysteresis=P, A=A, B_u=B, B_w=0.1 * B, C=C, D_u=np.zeros((2, 2)), D_w=np.zeros((2, 2)),
                        C_z=C, D_zu=np.zeros((2, 2)), sample_time_s=1 / 6400)


def test_order_zero_is_the_static_model() -> None:
    U = np.cumsum(np.random.default_rng(0).normal(size=(2000, 2)), axis=0)
    model = DynamicModel.static(P)
    assert (model.structure, model.order) == ("static", 0)
    np.testing.assert_allclose(simulate_dynamic(model, U), simulate(P, U), rtol=0, atol=1e-12)


def test_cascade_is_the_static_output_through_the_dynamics() -> None:
    rng = np.random.default_rng(1)
    model = _cascade(rng)
    U = np.cumsum(rng.normal(size=(3000, 2)), axis=0)
    _, expected, _ = signal.dlsim((model.A, model.B_w, model.C, model.D_w, model.sample_time_s), simulate(P, U))
    assert model.structure == "cascade"
    np.testing.assert_allclose(simulate_dynamic(model, U), expected, rtol=0, atol=1e-9)


def test_feedback_moves_with_amplitude_where_a_cascade_scales() -> None:
    """A feedback model's response is not proportional to the input; with B = Gamma = 0 it is linear."""
    rng = np.random.default_rng(2)
    model = _feedback(rng)
    U = rng.normal(size=(4000, 2))
    Y1, Y3 = simulate_dynamic(model, U), simulate_dynamic(model, 3 * U)
    assert model.structure == "feedback"
    assert np.max(np.abs(Y3 - 3 * Y1)) > 1e-3 * np.max(np.abs(Y3))
    linear = DynamicModel(**{**model.__dict__, "hysteresis": P.replace(B=np.zeros((2, 2)), Gamma=np.zeros((2, 2)))})
    np.testing.assert_allclose(simulate_dynamic(linear, 3 * U), 3 * simulate_dynamic(linear, U), atol=1e-9)


@pytest.mark.parametrize("make", [_cascade, _feedback])
def test_a_continuation_is_exact(make) -> None:
    rng = np.random.default_rng(3)
    model = make(rng)
    U = rng.normal(size=(2000, 2)) * 20
    whole = simulate_dynamic(model, U)
    first, state = simulate_dynamic(model, U[:700], return_state=True)
    np.testing.assert_array_equal(np.vstack([first, simulate_dynamic(model, U[700:], state=state)]), whole)


def test_periodic_state_is_the_steady_state_of_repeated_periods() -> None:
    rng = np.random.default_rng(4)
    model = _feedback(rng)
    U = rng.normal(size=(1024, 2)) * 20
    steady = simulate_dynamic(model, np.vstack([U] * 8))[-1024:]
    np.testing.assert_allclose(simulate_dynamic(model, U, state=periodic_state(model, U)), steady, atol=1e-9)


def test_estimate_state_matches_the_first_samples_and_predicts_the_rest() -> None:
    rng = np.random.default_rng(5)
    model = _feedback(rng)
    U = rng.normal(size=(1024, 2)) * 20
    measured = simulate_dynamic(model, U, state=State(x=rng.normal(size=model.order), h=np.zeros(2)))
    from_rest = simulate_dynamic(model, U)
    estimated = simulate_dynamic(model, U, state=estimate_state(model, U, measured, 100))
    assert np.max(np.abs(estimated - measured)) < 1e-3 * np.max(np.abs(from_rest - measured))


def test_estimate_state_estimates_the_hysteresis_state_when_asked_and_for_a_static_model() -> None:
    rng = np.random.default_rng(7)
    model = _feedback(rng)
    U = rng.normal(size=(1024, 2)) * 20
    truth = State(x=rng.normal(size=model.order), h=np.array([0.8, -0.5]))
    measured = simulate_dynamic(model, U, state=truth)
    estimated = estimate_state(model, U, measured, 100, hysteresis=True)
    np.testing.assert_allclose(simulate_dynamic(model, U, state=estimated), measured, rtol=0, atol=1e-8)
    static = DynamicModel.static(P)
    measured = simulate_dynamic(static, U, state=State(x=np.zeros(0), h=np.array([1.5, -0.8])))
    h0 = estimate_state(static, U, measured, 50).h
    np.testing.assert_allclose(h0, [1.5, -0.8], atol=1e-8)


def test_unstable_or_inconsistent_models_are_refused() -> None:
    rng = np.random.default_rng(6)
    good = _cascade(rng)
    with pytest.raises(InputError, match="not stable"):
        DynamicModel(**{**good.__dict__, "A": 1.01 * np.eye(good.order)})
    with pytest.raises(InputError, match="shape"):
        DynamicModel(**{**good.__dict__, "C": np.zeros((2, 3))})
    with pytest.raises(InputError, match="sample time"):
        DynamicModel(**{**good.__dict__, "sample_time_s": 0.0})
    with pytest.raises(InputError, match="shape"):
        simulate_dynamic(good, np.zeros((10, 3)))


@pytest.mark.parametrize("make", [_cascade, _feedback])
def test_parameter_file_round_trip_of_a_dynamic_model(tmp_path, make) -> None:
    import json

    from mbwpipe.formats.params import read_params_file, save_params

    model = make(np.random.default_rng(7))
    save_params(tmp_path / "m.json", model)
    body = json.loads((tmp_path / "m.json").read_text())
    assert (body["version"], body["dynamics"]["structure"], body["dynamics"]["order"]) == (2, model.structure, 12)
    doc = read_params_file(tmp_path / "m.json")
    assert doc.model == model and doc.params == model.hysteresis and doc.structure == model.structure


def test_a_static_file_stays_version_1_and_reads_as_order_0(tmp_path) -> None:
    import json

    from mbwpipe.formats.params import read_params_file, save_params

    save_params(tmp_path / "s.json", P)
    assert json.loads((tmp_path / "s.json").read_text())["version"] == 1
    doc = read_params_file(tmp_path / "s.json")
    assert (doc.dynamics, doc.model.order, doc.structure) == (None, 0, "static")


def test_stages_that_need_a_static_model_refuse_a_dynamic_one(tmp_path) -> None:
    from typer.testing import CliRunner

    from mbwpipe.cli import app
    from mbwpipe.formats.params import load_params, save_params

    save_params(tmp_path / "m.json", _feedback(np.random.default_rng(8)))
    with pytest.raises(InputError, match="feedback model of order 12"):
        load_params(tmp_path / "m.json")
    res = CliRunner().invoke(app, ["sweep", str(tmp_path / "m.json"), "-o", str(tmp_path / "s.json")])
    assert res.exit_code == 2 and "takes a static model" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "s.json").exists()


def test_a_malformed_dynamics_table_is_a_format_error(tmp_path) -> None:
    import json

    from mbwpipe.errors import FormatError
    from mbwpipe.formats.params import read_params_file, save_params

    save_params(tmp_path / "m.json", _cascade(np.random.default_rng(9)))
    body = json.loads((tmp_path / "m.json").read_text())
    body["dynamics"]["ordre"] = body["dynamics"].pop("order")
    (tmp_path / "bad.json").write_text(json.dumps(body))
    with pytest.raises(FormatError, match="order"):
        read_params_file(tmp_path / "bad.json")
    body["dynamics"]["order"] = body["dynamics"].pop("ordre")
    body["dynamics"]["structure"] = "feedback"
    (tmp_path / "bad.json").write_text(json.dumps(body))
    with pytest.raises(FormatError, match="cascade"):
        read_params_file(tmp_path / "bad.json")


@pytest.mark.parametrize("make", [_cascade, _feedback])
def test_dc_gain_is_the_steady_state_with_the_hysteresis_at_rest(make) -> None:
    """The DC gain takes w = D_h z (h held at 0): the steady state of the model with A_h = B_h = Gamma_h = 0.
    A static model's is D."""
    import dataclasses

    np.testing.assert_array_equal(DynamicModel.static(P).dc_gain(), P.D)
    model = make(np.random.default_rng(4))
    zero = np.zeros_like(P.D)
    at_rest = dataclasses.replace(model, hysteresis=P.replace(A=zero, B=zero, Gamma=zero))
    u = np.array([1.0, -2.0])
    Y = simulate_dynamic(at_rest, np.tile(u, (4000, 1)))
    np.testing.assert_allclose(Y[-1], model.dc_gain() @ u, rtol=1e-9)
