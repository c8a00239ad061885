"""identify: known-parameter recovery, identifiability, rectangular systems."""

from __future__ import annotations

import numpy as np
import pytest

from mbwpipe.characterize import characterize
from mbwpipe.errors import IdentificationError, InputError
from mbwpipe.formats.recording import Experiment, Recording
from mbwpipe.identify import IdentifyOptions, fit_quality, identify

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
        IdentifyOptions(decimate_v=-1)


def test_unknown_experiment_subset(ideal_rec):
    with pytest.raises(InputError, match="no experiment"):
        identify(ideal_rec, IdentifyOptions(experiments=("major_q",)))


def test_staged_needs_one_input_experiments(ideal_rec):
    rec = Recording(ideal_rec.inputs, ideal_rec.outputs, (ideal_rec.experiment("multi_u"),), source="simulated")
    with pytest.raises(IdentificationError, match="one input at a time"):
        identify(rec, IdentifyOptions(method="staged"))
