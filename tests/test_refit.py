"""The nonlinear refit of augmented models (mbwpipe.diagnose.refit): true residual, joint parameters, kept Jacobians."""

from __future__ import annotations

import numpy as np
import pytest

from mbwpipe import BoucWenParams
from mbwpipe.augmented import simulate_augmented
from mbwpipe.diagnose.records import Record
from mbwpipe.diagnose.refit import KeptJacobian, Layout, Problem, refit_frozen, refit_model

RATE_HZ = 2000.0
TRUE = BoucWenParams(D=np.array([[0.15]]), A=np.array([[0.06]]), B=np.array([[0.006]]), Gamma=np.array([[0.001]]),
                     inputs=("a",), outputs=("p",))
EFFECTS = [{"type": "creep", "axes": ["p"], "driver": "output", "time_constants_s": [0.1, 1.0, 10.0],
            "weights": [[0.01, 0.03, 0.02]]},
           {"type": "asymmetry", "axes": ["p"], "even_fraction": [0.04], "driver": "input", "power": 2}]
NOISE_UM = 0.002


def _records(seed: int = 0) -> list[Record]:
    """Three records of the 1x1 device with output creep and asymmetry: a slow triangle-like sine, a hold
    pattern and a faster sine (fast records are simulated at full rate)."""
    rng = np.random.default_rng(seed)
    out = []
    for name, seconds, f, hold in (("slow", 20.0, 0.2, False), ("hold", 30.0, 0.05, True), ("fast", 2.0, 8.0, False)):
        t = np.arange(int(seconds * RATE_HZ) + 1) / RATE_HZ
        u = 200.0 * np.sin(2 * np.pi * f * t)
        if hold:
            u = 150.0 * np.sign(np.sin(2 * np.pi * f * t)) * (t > 0.5)
        U = u[:, None]
        Y = simulate_augmented(TRUE, EFFECTS, t, U) + NOISE_UM * rng.standard_normal((t.size, 1))
        keep = t > 0.25
        out.append(Record(name, t, U, Y, (0,), f > 5, hold, keep, np.zeros_like(Y)))
    return out


@pytest.fixture(scope="module")
def problem():
    recs = _records()
    units = [(q, r.keep) for q, r in enumerate(recs)]
    return Problem(recs, units, np.array([NOISE_UM]), drift=False)


def _start() -> Layout:
    """A start away from the truth: every weight halved, no even part, the core's hysteresis 20 % off."""
    core = BoucWenParams(D=TRUE.D * 1.03, A=TRUE.A * 0.8, B=TRUE.B * 1.2, Gamma=TRUE.Gamma, inputs=TRUE.inputs,
                         outputs=TRUE.outputs)
    tables = [dict(EFFECTS[0], weights=[[0.005, 0.015, 0.01]]), dict(EFFECTS[1], even_fraction=[0.0])]
    return Layout(core, tables, RATE_HZ)


def test_layout_round_trip_and_bounds():
    layout = _start()
    x, lb, ub, steps = layout.pack()
    assert layout.size == 4 + 3 + 1 and x.shape == lb.shape == ub.shape == steps.shape == (8,)
    p, tables = layout.unpack(x)
    np.testing.assert_array_equal(p.A, layout.params.A)
    assert tables[0]["weights"] == [[0.005, 0.015, 0.01]] and tables[1]["even_fraction"] == [0.0]
    assert np.all(lb[4:7] == 0.0)  # creep weights are non-negative
    x2 = x.copy()
    x2[4] = 0.5
    assert layout.unpack(x2)[1][0]["weights"][0][0] == 0.5
    assert layout.tables[0]["weights"][0][0] == 0.005  # unpack does not touch the layout's own tables


def test_refit_reaches_the_noise_and_recovers_the_effects(problem):
    units = list(range(len(problem.units)))
    layout = _start()
    start_cost = float(np.sum(problem.residual(*layout.unpack(layout.pack()[0]), units) ** 2))
    fit = refit_model(problem, layout, units, max_nfev=30)
    chi2_per_sample = 2 * fit.result.cost / fit.result.fun.size
    assert start_cost / fit.result.fun.size > 100  # the start is far off ...
    assert chi2_per_sample < 1.2  # ... the refit is at the noise (chi2 ~ 1 per sample)
    np.testing.assert_allclose(fit.tables[1]["even_fraction"], [0.04], rtol=0.05)
    np.testing.assert_allclose(np.sum(fit.tables[0]["weights"]), 0.06, rtol=0.05)
    np.testing.assert_allclose(fit.params.A, TRUE.A, rtol=0.05)


def test_refit_is_bit_reproducible_whatever_the_threads(problem, monkeypatch):
    units = list(range(len(problem.units)))
    fits = []
    for threads in ("1", "3", "3"):
        monkeypatch.setenv("MBWPIPE_THREADS", threads)
        fits.append(refit_model(problem, _start(), units, max_nfev=6))
    for fit in fits[1:]:
        assert fit.x.tobytes() == fits[0].x.tobytes() and fit.result.fun.tobytes() == fits[0].result.fun.tobytes()
    assert fits[0].result.nfev > 1 and not np.array_equal(fits[0].x, _start().pack()[0])  # it moved


def test_a_model_over_the_integration_cap_is_not_simulated():
    from mbwpipe.model import integration_steps

    recs = _records()
    problem = Problem(recs, [(q, r.keep) for q, r in enumerate(recs)], np.array([NOISE_UM]), drift=False, core=TRUE)
    assert problem.work == pytest.approx(1.0, abs=0.01)  # the classical model cuts (almost) no step
    wild = BoucWenParams(D=TRUE.D, A=TRUE.A, B=TRUE.B * 200, Gamma=TRUE.Gamma, inputs=TRUE.inputs,
                         outputs=TRUE.outputs)  # hysteresis saturating within a volt
    fast = 2  # 5 V per sample: 140 sub-steps per sample, over STEPS_PER_SAMPLE_CAP; the slow sine stays under
    assert integration_steps(wild, problem.records[fast].U) > 20 * problem.records[fast].t.size
    assert np.isnan(problem.simulate(wild, [], fast)).all()
    assert np.isfinite(problem.simulate(wild, [], 0)).all() and np.isfinite(problem.simulate(TRUE, [], fast)).all()
    # a refit from there refuses the step into it (NaN cost) and does not wait for its simulation
    assert np.isnan(problem.residual(wild, [], [fast])).all()


def test_kept_jacobian_refit_never_raises_the_cost_and_keeps_its_budget(problem):
    units = list(range(len(problem.units)))
    truth = Layout(TRUE, EFFECTS, RATE_HZ)
    x, _, _, steps = truth.pack()
    J = problem.jacobian(truth, x, problem.residual(TRUE, EFFECTS, units), steps, units)
    kept = KeptJacobian.split(problem, units, J)
    np.testing.assert_allclose(sum(kept.normals.values()), J.T @ J, rtol=1e-10)
    train = [0, 1]
    layout = _start()
    start = float(np.sum(problem.residual(*layout.unpack(layout.pack()[0]), train) ** 2))
    fit = refit_frozen(problem, layout, train, kept, max_nfev=5)
    assert fit.result.nfev <= 5
    assert 2 * fit.result.cost < 0.1 * start  # the Jacobian of a nearby point still brings most of the way
    # the held-out record is predicted close to its noise by the model fitted without it
    err = problem.unit_errors(fit.params, fit.tables, 2)
    assert err[0] / problem.rows[2].size < 3.0


def test_jacobian_columns_resumed_from_an_effect_equal_the_full_chain(problem):
    """An effect column re-runs the chain from its effect (those before it kept): the same numbers, to the bit,
    as simulating the whole model again, and the same Jacobian column."""
    layout = _start()
    params, tables = layout.unpack(layout.pack()[0])
    fx, Uc, Yc = problem._core(params, tables, 2)
    chain = problem.chain(fx, 2, Uc, Yc)
    assert len(chain) == len(fx) + 1
    whole = problem.simulate(params, tables, 2)
    for start in range(len(fx) + 1):
        np.testing.assert_array_equal(problem.resume(fx, 2, Uc, chain[start], start), whole)
    # a column of each effect (creep weight, even part) against the forward difference of the whole residual
    x, _, _, steps = layout.pack()
    units = list(range(len(problem.units)))
    f0 = problem.residual(*layout.unpack(x), units)
    J = problem.jacobian(layout, x, f0, steps, units)
    for c in (layout.n_theta, layout.size - 1):
        xc = x.copy()
        xc[c] += steps[c]
        np.testing.assert_array_equal(J[:, c], (problem.residual(*layout.unpack(xc), units) - f0) / steps[c])
