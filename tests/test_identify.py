"""identify: known-parameter recovery, identifiability, rectangular systems."""

from __future__ import annotations

import numpy as np
import pytest

from mbwpipe.characterize import characterize
from mbwpipe.errors import IdentificationError, InputError
from mbwpipe.formats.recording import Experiment, Recording
from mbwpipe.identify import IdentifyOptions, fit_quality, identify, share_pct

from .conftest import rect_rig

FIELDS = ("D", "A", "B", "Gamma")


def assert_direct_within(params, truth, rel):
    for f in FIELDS:
        got, want = np.diag(getattr(params, f)), np.diag(getattr(truth, f))
        np.testing.assert_allclose(got, want, rtol=rel, err_msg=f)


def assert_coupling_combinations_within(params, truth, rel):
    n, k = truth.shape
    off = ~np.eye(n, k, dtype=bool)
    da, da_true = (params.D - params.A)[off], (truth.D - truth.A)[off]
    np.testing.assert_allclose(da, da_true, rtol=rel, atol=rel * 1e-3)
    for f in ("B", "Gamma"):
        got, want = getattr(params, f)[off], getattr(truth, f)[off]
        # relative where the entry matters, absolute (2 % of 1e-4 1/V) where it is ~0
        np.testing.assert_allclose(got, want, rtol=rel, atol=rel * 1e-4, err_msg=f)


def assert_curves_within(params, rec, pct):
    q = fit_quality(params, rec)
    for name, outs in q["experiments"].items():
        for out, v in outs.items():
            assert v["rms_pct"] < pct, (name, out, v)


def test_ideal_default_rig_staged(ideal_rig, ideal_rec):
    res = identify(ideal_rec, IdentifyOptions(method="staged"))
    truth = ideal_rig.params
    assert_direct_within(res.params, truth, 0.01)
    assert_coupling_combinations_within(res.params, truth, 0.02)
    one_input = Recording(ideal_rec.inputs, ideal_rec.outputs,
                          tuple(e for e in ideal_rec.experiments if len(e.excited) == 1), source="simulated")
    assert_curves_within(res.params, one_input, 0.2)
    # ... but the conventional split misses simultaneous motion (why identify uses multi_u when present)
    miss = fit_quality(res.params, ideal_rec)["experiments"]["multi_u"]
    assert max(v["rms_pct"] for v in miss.values()) > 1.0
    ident = res.identifiability
    # one-input data: each D_ij, A_ij (i != j) pair is known only through D_ij - A_ij
    determined = sorted(u["determined"] for u in ident["undetermined"])
    assert determined == sorted(f"D[{i},{j}] - A[{i},{j}]" for i in "xyz" for j in "xyz" if i != j)
    assert ident["rank"] == 30 and ident["method"] == "staged"
    # the documented convention fixes the split: A_ij / D_ij = A_jj / D_jj
    p = res.params
    for i in range(3):
        for j in range(3):
            if i != j:
                assert p.A[i, j] / p.D[i, j] == pytest.approx(p.A[j, j] / p.D[j, j], rel=1e-9)


def test_ideal_default_rig_joint_resolves_the_split(ideal_rig, ideal_fit, ideal_rec):
    truth, p = ideal_rig.params, ideal_fit.params
    assert ideal_fit.identifiability["undetermined"] == []
    assert ideal_fit.identifiability["rank"] == 36
    assert_direct_within(p, truth, 0.01)
    assert_coupling_combinations_within(p, truth, 0.02)
    # and now D_ij and A_ij separately
    np.testing.assert_allclose(p.D, truth.D, rtol=0.02, atol=2e-5)
    np.testing.assert_allclose(p.A, truth.A, rtol=0.02, atol=2e-5)
    assert_curves_within(p, ideal_rec, 0.2)


def test_noisy_rig_fits_to_the_noise_floor(noisy_rig, noisy_fit, noisy_rec):
    sigma = 0.02
    for name, outs in noisy_fit.fit["experiments"].items():
        for out, v in outs.items():
            assert v["rms_um"] == pytest.approx(sigma, rel=0.05), (name, out)
    assert_direct_within(noisy_fit.params, noisy_rig.params, 0.01)


@pytest.mark.parametrize("n,k,seed", [(3, 3, 11), (2, 3, 5), (3, 2, 6), (1, 1, 3)])
def test_parameters_drawn_away_and_rectangular(n, k, seed):
    rig = rect_rig(n, k, seed=seed)
    rec = characterize(rig)
    res = identify(rec)
    truth = rig.params
    assert res.params.shape == (n, k)
    assert_direct_within(res.params, truth, 0.01)
    m = min(n, k)
    np.testing.assert_allclose(res.params.D - res.params.A, truth.D - truth.A, rtol=0.02, atol=2e-5)
    np.testing.assert_allclose(res.params.B[:, :m], truth.B[:, :m], rtol=0.02, atol=2e-6)
    np.testing.assert_allclose(res.params.Gamma[:, :m], truth.Gamma[:, :m], rtol=0.02, atol=2e-6)
    assert_curves_within(res.params, rec, 0.2)
    if k > n:
        # padding columns of B, Gamma are structurally void and stay at zero
        assert np.all(res.params.B[:, n:] == 0) and np.all(res.params.Gamma[:, n:] == 0)
        assert "j >= n" in res.identifiability["structural_zeros"]


def test_joint_from_multi_input_data_only(ideal_rig, ideal_rec):
    rec = Recording(ideal_rec.inputs, ideal_rec.outputs, (ideal_rec.experiment("multi_u"),), source="simulated")
    res = identify(rec)
    assert res.identifiability["method"] == "joint"
    np.testing.assert_allclose(np.diag(res.params.D), np.diag(ideal_rig.params.D), rtol=0.01)
    assert_curves_within(res.params, ideal_rec, 0.5)


def test_fit_report_shape(ideal_fit):
    tr = ideal_fit.fit["transfers"]
    assert set(tr) == {f"{o}<-{i}" for o in "xyz" for i in "xyz"}
    assert all({"rms_um", "range_um", "rms_pct"} <= set(v) for v in tr.values())
    assert {"major_x", "minor_z", "multi_u"} <= set(ideal_fit.fit["experiments"])


def test_no_moving_input_is_an_error():
    t = np.arange(100) / 1e3
    rec = Recording(("x",), ("x",), (Experiment("rest", t, np.zeros((100, 1)), np.zeros((100, 1))),))
    with pytest.raises(IdentificationError, match="no experiment moves"):
        identify(rec)


def test_output_without_response_is_an_error():
    t = np.arange(1000) / 1e3
    u = 100 * np.sin(2 * np.pi * t)[:, None]
    rec = Recording(("x",), ("x",), (Experiment("flat", t, u, np.zeros((1000, 1))),))
    with pytest.raises(IdentificationError):
        identify(rec)


def test_bad_options():
    with pytest.raises(InputError):
        IdentifyOptions(method="magic")
    with pytest.raises(InputError):
        IdentifyOptions(decimate=-1)


def test_unknown_experiment_subset(ideal_rec):
    with pytest.raises(InputError, match="no experiment"):
        identify(ideal_rec, IdentifyOptions(experiments=("major_q",)))


def test_staged_needs_one_input_experiments(ideal_rec):
    rec = Recording(ideal_rec.inputs, ideal_rec.outputs, (ideal_rec.experiment("multi_u"),), source="simulated")
    with pytest.raises(IdentificationError, match="one input at a time"):
        identify(rec, IdentifyOptions(method="staged"))


# --------------------------------------------------------------------------
# any device: unit invariance, other excitations, unknown start, bad corners
# --------------------------------------------------------------------------

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from mbwpipe.model import change_units, simulate  # noqa: E402


def _scaled(rec, c, s):
    """The same recording with input j in units of 1/c_j V (U * c) and outputs times s."""
    exps = tuple(Experiment(e.name, e.t, e.U * c, e.Y * s, excited=e.excited, kind=e.kind) for e in rec.experiments)
    return Recording(rec.inputs, rec.outputs, exps, source=rec.source)


def test_change_units_is_exact():
    rig = rect_rig(3, 2, seed=4)
    p = rig.params
    U = characterize(rig).experiments[-1].U
    c, s = np.array([1e-2, 3e2]), np.array([1e3, 1.0, 2e-3])
    q = change_units(p, input_scale=1 / c, output_scale=1 / s)
    Y = simulate(p, U) * s
    # equal to the kernel's integration accuracy (sign changes located to ~1e-10 of the range)
    assert np.all(np.abs(simulate(q, U * c) - Y) <= 1e-9 * np.ptp(Y, axis=0))
    back = change_units(q, input_scale=c, output_scale=s)
    for f in ("D", "A", "B", "Gamma"):
        np.testing.assert_allclose(getattr(back, f), getattr(p, f), rtol=1e-13)


@settings(max_examples=8, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(shape=st.sampled_from([(1, 1), (3, 3), (2, 3)]), seed=st.integers(0, 50),
       suite=st.sampled_from(["paper", "multisine", "unipolar"]),
       log_c=st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),
       out_unit=st.sampled_from([1.0, 1e3, 1e-3]))
def test_identification_is_unit_invariant(shape, seed, suite, log_c, out_unit):
    n, k = shape
    rig = rect_rig(n, k, seed=seed, noise=0.01)
    rec = characterize(rig, suite=suite)
    c, s = 10.0 ** np.array(log_c[:k]), np.full(n, out_unit)
    base = identify(rec).params
    other = identify(_scaled(rec, c, s)).params
    # parameters transform exactly: column j of D, A, B, Gamma by 1/c_j (and the output unit)
    want = change_units(base, input_scale=1 / c, output_scale=1 / s)
    # (to 1e-6 of each matrix's scale; Gamma is measured on the scale of B, its natural unit)
    for f, scale in (("D", "D"), ("A", "D"), ("B", "B"), ("Gamma", "B")):
        got, ref = getattr(other, f), getattr(want, f)
        np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-6 * np.abs(getattr(want, scale)).max(), err_msg=f)
    # and predict the same to 1e-6 of range
    for e in rec.experiments:
        y0 = simulate(base, e.U)
        y1 = simulate(other, e.U * c) / s
        assert np.max(np.abs(y1 - y0)) <= 1e-6 * np.ptp(e.Y), e.name


def _prediction_error_pct(params, truth_rig):
    """Worst RMS per experiment and output of ``params`` against the noise-free plant on the standard suite,
    in % of that output's range over the suite."""
    std = characterize(truth_rig, suite="standard")  # its commands U; the truth is the noise-free model
    truth = [simulate(truth_rig.params, e.U) for e in std.experiments]
    rng = np.max([np.ptp(y, axis=0) for y in truth], axis=0)
    worst = 0.0
    for e, y in zip(std.experiments, truth):
        r = simulate(params, e.U) - y
        r -= r.mean(axis=0)
        worst = max(worst, float(np.max(100 * np.sqrt(np.mean(r**2, axis=0)) / rng)))
    return worst


@pytest.mark.parametrize("suite,n,k,seed", [("multisine", 3, 3, 21), ("multisine", 2, 3, 22),
                                            ("unipolar", 3, 3, 23), ("unipolar", 2, 3, 24)])
def test_multisine_only_and_unipolar_only_identification(suite, n, k, seed):
    rig = rect_rig(n, k, seed=seed, noise=0.02)  # 20 nm sensor noise
    rec = characterize(rig, suite=suite)
    if suite == "multisine":
        assert all(len(e.excited) == k for e in rec.experiments)  # no one-input experiment at all
    else:
        assert all(e.U.min() >= 0 for e in rec.experiments)
    res = identify(rec)
    assert _prediction_error_pct(res.params, rig) <= 0.15


def test_unknown_initial_state_is_fitted():
    # a 1x1 actuator recorded from the middle of its history: the record starts at 60 V in an unknown state
    from mbwpipe import BoucWenParams

    p = BoucWenParams(D=[[0.16]], A=[[0.06]], B=[[0.007]], Gamma=[[0.002]], inputs=("x",), outputs=("x",))
    t = np.arange(60_000) / 5e3
    u = 150 * np.sin(2 * np.pi * 0.8 * t) * np.minimum(1.0, 0.2 + t / 4)  # growing loops
    y = simulate(p, u[:, None])[:, 0]
    cut = 3_300  # u[cut] = +60 V on a falling branch: state far from 0
    rng = np.random.default_rng(3)
    yl = y[cut:] + rng.normal(0, 0.01, y.size - cut) - 1.7  # 10 nm noise, a sensor offset
    rec = Recording(("x",), ("x",), (Experiment("lab", t[cut:] - t[cut], u[cut:, None], yl[:, None]),), source="lab")
    res = identify(rec)  # auto: lab data starting mid-loop -> rest rejected, initial state fitted
    assert res.stages[0]["initial_state_choice"]["chosen"] == "fit"
    got = res.params
    np.testing.assert_allclose([got.D[0, 0], got.A[0, 0], got.B[0, 0], got.Gamma[0, 0]],
                               [0.16, 0.06, 0.007, 0.002], rtol=0.03)
    h_true = float(simulate_state_1x1(p, u[: cut + 1]))
    assert res.initial_states["lab"][0] == pytest.approx(h_true, abs=0.05)
    assert res.fit["transfers"]["x<-x"]["rms_um"] < 0.0105
    # from h = 0 instead, the same data give a clearly worse model
    zero = identify(rec, IdentifyOptions(initial_state="zero"))
    assert zero.fit["transfers"]["x<-x"]["rms_um"] > 2 * res.fit["transfers"]["x<-x"]["rms_um"]


def simulate_state_1x1(p, u):
    from mbwpipe.model import simulate_state

    return simulate_state(p, u[:, None])[-1, 0]


def test_degenerate_corner_is_refused_not_returned():
    # a lightly damped 30 Hz mode driven by a 4-48 Hz multisine: the best static loops have B = -Gamma
    from scipy import signal

    from mbwpipe.protocols import multisine

    t = np.arange(40_000) / 1e4
    u = multisine(t, amplitude=100, frequency_hz=4.0, phase_seed=1)
    w0 = 2 * np.pi * 30
    _, y, _ = signal.lsim(signal.TransferFunction([0.1 * w0**2], [1, 0.1 * w0, w0**2]), u, t)
    rec = Recording(("x",), ("x",), (Experiment("ms", t, u[:, None], y[:, None]),), source="simulated")
    with pytest.raises(IdentificationError, match="degenerate corner.*B ~ -Gamma.*model class is wrong: mbwpipe diagnose REC without --params"):
        identify(rec)


def test_parameter_errors_and_explained_variance(noisy_fit):
    se = noisy_fit.fit["parameter_errors"]["standard_errors"]
    assert all(v is not None and v > 0 for f in ("D", "A", "B", "Gamma") for v in np.diag(np.array(se[f], float)))
    # direct entries are known to better than 1 % from 20 nm noise on +-200 V loops
    D = noisy_fit.params.D
    assert all(se["D"][j][j] < 0.01 * D[j, j] for j in range(3))
    assert all(noisy_fit.fit["transfers"][f"{a}<-{a}"]["explained"] > 0.999 for a in "xyz")
    assert noisy_fit.fit["warnings"] == []


def test_dynamics_dominated_device_is_flagged():
    # a 1x1 device whose output is a lightly damped 30 Hz mode driven at 25 Hz: a loop fits, badly
    from scipy import signal

    t = np.arange(40_000) / 1e4
    u = 100 * np.sin(2 * np.pi * 25 * t)
    w0 = 2 * np.pi * 30
    _, y, _ = signal.lsim(signal.TransferFunction([0.1 * w0**2], [1, 0.04 * w0, w0**2]), u, t)
    rec = Recording(("x",), ("x",), (Experiment("fast", t, u[:, None], y[:, None]),), source="simulated")
    res = identify(rec)
    assert res.fit["transfers"]["x<-x"]["explained"] < 0.99
    assert any("diagnose" in w for w in res.fit["warnings"])


def test_a_multisine_on_every_input_is_flagged_per_output():
    # two inputs moved together; output y carries a lag the static model lacks, output x is the model
    from mbwpipe import BoucWenParams
    from mbwpipe.model import simulate

    p = BoucWenParams(D=[[1.0, 0.1], [0.1, 1.0]], A=[[0.4, 0.0], [0.0, 0.4]], B=[[0.02, 0.0], [0.0, 0.02]],
                      Gamma=[[0.005, 0.0], [0.0, 0.005]], inputs=("x", "y"), outputs=("x", "y"))
    t = np.arange(4_000) / 1e3
    U = np.column_stack([100 * np.sin(2 * np.pi * 3 * t), 100 * np.sin(2 * np.pi * 5 * t + 1.0)])
    Y = simulate(p, U)
    Y[:, 1] = Y[:, 1] + 30 * np.sin(2 * np.pi * 5 * t + 2.0)
    rec = Recording(("x", "y"), ("x", "y"), (Experiment("ms", t, U, Y),), source="simulated")
    fit = fit_quality(p, rec)
    assert fit["transfers"] == {}  # no one-input experiment: no transfer figures
    assert fit["outputs"]["x"]["explained"] > 0.999 and fit["outputs"]["y"]["explained"] < 0.99
    [warning] = fit["warnings"]
    assert warning.startswith(f"y: the static hysteresis model explains only {share_pct(fit['outputs']['y']['explained'])} %")
    assert "diagnose" in warning


def test_share_pct_never_rounds_up_to_a_threshold():
    assert share_pct(0.98999) == "98.99" and share_pct(0.99) == "99.00" and share_pct(1.0) == "100.00"
    assert share_pct(0.57) == "57.00"


def test_max_seconds_stops_at_the_best_point(ideal_rec):
    res = identify(ideal_rec, IdentifyOptions(max_seconds=0.05))
    assert any("time limit" in s.get("message", "") for s in res.stages)


def test_rest_initial_state_reaches_the_first_command_from_0_v():
    # a record that starts with a command step from rest: h = 0 at 0 V, then 1.8 V at the first sample
    from mbwpipe import BoucWenParams

    p = BoucWenParams(D=[[20.0]], A=[[9.0]], B=[[0.45]], Gamma=[[0.07]], inputs=("x",), outputs=("x",))
    t = np.arange(4_000) / 200.0
    u = 1.8 + 1.8 * np.sin(2 * np.pi * t)
    y = simulate(p, np.concatenate([[0.0], u])[:, None])[1:, 0]  # the jump from 0 V is part of the history
    y = y + np.random.default_rng(5).normal(0.0, 0.02, y.size)
    rec = Recording(("x",), ("x",), (Experiment("m", t, u[:, None], y[:, None]),), source="lab")
    res = identify(rec, IdentifyOptions(initial_state="rest"))
    got = res.params
    np.testing.assert_allclose([got.D[0, 0], got.A[0, 0], got.B[0, 0], got.Gamma[0, 0]], [20.0, 9.0, 0.45, 0.07],
                               rtol=0.03)
    assert res.fit["transfers"]["x<-x"]["rms_um"] < 0.021
    assert res.stages[0]["initial_state"].startswith("rest")


def _from_rest_and_mid_loop():
    """One 0-3.6 V amplitude at 1 Hz (the P-885 protocol): a record that starts with the step from rest, and the
    same actuator recorded from a falling branch after 1.65 cycles (a state far from the one rest implies)."""
    from mbwpipe import BoucWenParams

    p = BoucWenParams(D=[[20.0]], A=[[9.0]], B=[[0.45]], Gamma=[[0.07]], inputs=("x",), outputs=("x",))
    t = np.arange(4_330) / 200.0
    u = 1.8 + 1.8 * np.sin(2 * np.pi * t)
    y = simulate(p, np.concatenate([[0.0], u])[:, None])[1:, 0] + np.random.default_rng(6).normal(0.0, 0.02, t.size)
    cut = 330
    rest = Experiment("m", t[:4_000], u[:4_000, None], y[:4_000, None])
    mid = Experiment("m", t[cut:] - t[cut], u[cut:, None], y[cut:, None])
    return p, rest, mid


def test_auto_initial_state_on_lab_records_keeps_rest_unless_the_record_rejects_it():
    p, rest_exp, mid_exp = _from_rest_and_mid_loop()
    from_rest = Recording(("x",), ("x",), (rest_exp,), source="lab")
    res = identify(from_rest)
    choice = res.stages[0]["initial_state_choice"]
    assert choice["chosen"] == "rest" and choice["reason"].startswith("rest kept")
    assert res.stages[0]["initial_state"].startswith("rest")
    explicit = identify(from_rest, IdentifyOptions(initial_state="rest"))
    np.testing.assert_array_equal(res.params.A, explicit.params.A)
    # recorded mid-loop, rest leaves a misfit that a free state removes: fitted, and the parameters recovered
    mid = identify(Recording(("x",), ("x",), (mid_exp,), source="lab"))
    assert mid.stages[0]["initial_state_choice"]["chosen"] == "fit"
    got = mid.params
    np.testing.assert_allclose([got.D[0, 0], got.A[0, 0], got.B[0, 0], got.Gamma[0, 0]], [20.0, 9.0, 0.45, 0.07],
                               rtol=0.03)
    # from rest again, with what a real stack adds (4 % creep through a 2 s lag, one sample of sensor delay): a
    # free state absorbs the creep's start and halves the misfit, not enough to reject rest
    from scipy import signal

    _, creep, _ = signal.lsim(([0.04 * 20.0], [2.0, 1.0]), rest_exp.U[:, 0], rest_exp.t)
    y_real = np.concatenate([rest_exp.Y[:1, 0], rest_exp.Y[:-1, 0]]) + creep
    real = identify(Recording(("x",), ("x",), (Experiment("m", rest_exp.t, rest_exp.U, y_real[:, None]),),
                              source="lab"))
    assert real.stages[0]["initial_state_choice"]["chosen"] == "rest"
    # a simulated recording keeps h = 0 at its first sample, whatever it holds
    sim = identify(Recording(("x",), ("x",), (mid_exp,), source="simulated"))
    assert "initial_state_choice" not in sim.stages[0] and sim.stages[0]["initial_state"].startswith("zero")
