"""compensate with a model with dynamics: the cascade inverted (stable inversion, then Eq. 17-18), the rest refused."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import linalg, signal
from typer.testing import CliRunner

from mbwpipe import BoucWenParams
from mbwpipe._stable_inverse import preview_needed, stable_inverse, tracker
from mbwpipe.cli import app
from mbwpipe.compensate import CompensateOptions, feedforward, feedforward_dynamic, run_log_dynamic
from mbwpipe.dynamics import DynamicModel, simulate_dynamic
from mbwpipe.errors import InputError
from mbwpipe.formats.params import save_params
from mbwpipe.formats.rig import parse_rig

from .conftest import rig_text

FS = 5000.0  # Hz, the model's sample rate
NAMES = ("x", "y", "z")
# a 3-axis hysteresis (the paper's Eq. 22-23 on x and y, a stiffer z), µm/V
HYST = BoucWenParams(D=[[0.1663, 0.004, 0.002], [0.003, 0.1587, 0.002], [0.004, 0.003, 0.08]],
                     A=[[0.0616, 0.0, 0.0], [0.0, 0.0595, 0.0], [0.0, 0.0, 0.03]],
                     B=[[0.0073, 0, 0], [0, 0.0069, 0], [0, 0, 0.0071]],
                     Gamma=[[0.0016, 0, 0], [0, 0.0015, 0], [0, 0, 0.0017]], inputs=NAMES, outputs=NAMES)


def _mode(f_hz: float, zeta: float, weight: float, zero_hz: float | None):
    """One mode of unit DC gain, states (q, q'/w); with ``zero_hz`` the sensor reads q - q'/z (a zero at s = z)."""
    w = 2 * np.pi * f_hz
    C = [[weight, 0.0 if zero_hz is None else -weight * w / (2 * np.pi * zero_hz)]]
    return np.array([[0.0, w], [-w, -2 * zeta * w]]), np.array([[0.0], [w]]), np.array(C)


def plant(nmp: bool):
    """A 3x3 G(z), zero-order hold at FS: two lightly damped modes on x and y (a zero in the right half-plane on
    each when ``nmp``: a non-collocated sensor), one on z, couplings of 2-6 %; D = 0 (relative degree 1)."""
    sign = 1.0 if nmp else -1.0
    axes = [[(700.0, 0.02, 0.9, sign * 3000.0), (1900.0, 0.03, 0.1, None)],
            [(800.0, 0.015, 0.85, sign * 3500.0), (2100.0, 0.02, 0.15, None)],
            [(1200.0, 0.03, 1.0, None)]]
    parts = [[_mode(*m) for m in modes] for modes in axes]
    A = linalg.block_diag(*[linalg.block_diag(*[p[0] for p in ax]) for ax in parts])
    B = linalg.block_diag(*[np.vstack([p[1] for p in ax]) for ax in parts])
    C = np.array([[1.0, 0.05, 0.02], [0.04, 1.0, 0.03], [0.06, 0.05, 1.0]]) @ linalg.block_diag(
        *[np.hstack([p[2] for p in ax]) for ax in parts])
    Ad, Bd, Cd, Dd, _ = signal.cont2discrete((A, B, C, np.zeros((3, 3))), 1 / FS, method="zoh")
    return Ad, Bd, Cd, Dd


def transmission_zeros(A, B, C, D):
    m = A.shape[0]
    pencil = np.block([[np.eye(m), np.zeros_like(B)], [np.zeros_like(C), np.zeros_like(D)]])
    z = linalg.eigvals(np.block([[A, B], [C, D]]), pencil)
    return z[np.isfinite(z)]


def cascade(nmp: bool = True, **change) -> DynamicModel:
    A, B, C, D = plant(nmp)
    m = A.shape[0]
    fields = dict(hysteresis=HYST, A=A, B_u=np.zeros((m, 3)), B_w=B, C=C, D_u=np.zeros((3, 3)), D_w=D,
                  C_z=np.zeros((3, m)), D_zu=np.eye(3), sample_time_s=1 / FS, inputs=NAMES, outputs=NAMES)
    return DynamicModel(**(fields | change))


def feedback() -> DynamicModel:
    A, B, C, D = plant(False)
    return DynamicModel(hysteresis=HYST, A=A, B_u=B, B_w=0.1 * B, C=C, D_u=np.zeros((3, 3)), D_w=D,
                        C_z=0.01 * C, D_zu=np.zeros((3, 3)), sample_time_s=1 / FS, inputs=NAMES, outputs=NAMES)


def lissajous_3d(duration_s: float = 0.4):
    """100 / 75 / 230 Hz on x / y / z (15, 15, 0.5 µm), from rest to rest (sin^2 over 40 ms at both ends)."""
    t = np.arange(int(round(duration_s * FS)) + 1) / FS
    env = np.sin(0.5 * np.pi * np.clip(np.minimum(t, t[-1] - t) / 0.04, 0.0, 1.0)) ** 2
    R = np.c_[15 * np.sin(2 * np.pi * 100 * t), 15 * np.sin(2 * np.pi * 75 * t + 0.3),
              0.5 * np.sin(2 * np.pi * 230 * t)] * env[:, None]
    return t, R


def worst_pct(Y, R):
    """The largest error per axis over the whole record, % of the reference's range."""
    return 100 * np.max(np.abs(Y - R), axis=0) / np.ptp(R, axis=0)


@pytest.mark.parametrize("nmp", [True, False], ids=["non-minimum-phase", "minimum-phase"])
def test_cascade_commands_reproduce_the_reference(nmp):
    model = cascade(nmp)
    zeros = np.abs(transmission_zeros(*plant(nmp)))
    if nmp:  # zeros outside the unit circle: no stable causal inverse exists
        assert zeros.max() > 1.2
    else:  # every zero inside, one near -1 (the sampled modes' discretisation zero)
        assert zeros.max() < 1.0
    t, R = lissajous_3d()
    cmd = feedforward_dynamic(model, t, R)
    assert cmd.n_saturated == 0 and cmd.n_unconverged == 0
    Y = simulate_dynamic(model, cmd.U)
    np.testing.assert_array_equal(Y, cmd.Y_model)
    # the whole record, edges included: below 0.02 % of the range on every axis (0.0005-0.006 % is reached)
    assert np.all(worst_pct(Y, R) < 0.02)
    # the static compensator of the hysteresis alone misses by several % (tens on z, near its mode)
    static = worst_pct(simulate_dynamic(model, feedforward(HYST, t, R).U), R)
    assert np.all(static > 3.0)
    assert cmd.info["structure"] == "cascade" and cmd.info["preview_samples"] == t.size
    assert 0 < cmd.info["preview_needed_samples"] < t.size


def test_a_finite_preview_converges_to_the_whole_reference():
    A, B, C, D = plant(True)
    track = tracker(A, B, C, D)
    t, R = lissajous_3d()
    errors = []
    for L in (5, 50, 400):
        W = stable_inverse(track, R, preview=L)
        errors.append(worst_pct(signal.dlsim((A, B, C, D, 1 / FS), W)[1], R).max())
    assert errors[0] > errors[1] > errors[2]
    assert errors[0] > 0.5 and errors[2] < 1e-3  # % of range: a few samples are not enough, 400 are
    whole = stable_inverse(track, R)
    np.testing.assert_allclose(stable_inverse(track, R, preview=t.size), whole, rtol=0, atol=1e-9)
    assert preview_needed(track) < 1000


def test_refusals():
    t, R = lissajous_3d(0.02)
    with pytest.raises(InputError, match="hysteresis sits inside the dynamics' loop"):
        feedforward_dynamic(feedback(), t, R)
    m = cascade().order
    with pytest.raises(InputError, match="B_u or D_u"):
        feedforward_dynamic(cascade(D_u=0.01 * np.eye(3)), t, R)
    with pytest.raises(InputError, match="B_u or D_u"):
        feedforward_dynamic(cascade(B_u=np.ones((m, 3))), t, R)
    with pytest.raises(InputError, match="D_zu"):
        feedforward_dynamic(cascade(D_zu=2 * np.eye(3)), t, R)
    with pytest.raises(InputError, match="augmented"):
        feedforward_dynamic(cascade(), t, R, CompensateOptions(compensator="augmented"))
    with pytest.raises(InputError, match="model's rate"):
        feedforward_dynamic(cascade(), t * 2, R)


def _files(tmp_path, model):
    save_params(tmp_path / "m.json", model)
    t, R = lissajous_3d()
    np.savetxt(tmp_path / "ref.csv", np.c_[t, R], delimiter=",", header="t,y_x,y_y,y_z", comments="")
    return tmp_path / "m.json", tmp_path / "ref.csv"


def _run(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def _one_line_refusal(res, fragment):
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("mbwpipe compensate: error: ") and fragment in lines[0], lines


def test_cli_refuses_a_feedback_model_in_one_line(tmp_path):
    params, ref = _files(tmp_path, feedback())
    for out in (["--export", tmp_path / "cmd.csv"], ["-o", tmp_path / "run.mcap"], ["--export-c", tmp_path / "c"]):
        res = _run("compensate", params, *(["-r", ref] if out[0] != "--export-c" else []), *out)
        _one_line_refusal(res, "the hysteresis sits inside the dynamics' loop")
        assert not out[1].exists()


def test_cli_exports_the_commands_of_a_cascade(tmp_path):
    params, ref = _files(tmp_path, cascade())
    res = _run("compensate", params, "-r", ref, "--export", tmp_path / "cmd.csv")
    assert res.exit_code == 0, res.output
    assert "2001 commands for inputs x, y, z" in res.stdout
    U = np.loadtxt(tmp_path / "cmd.csv", delimiter=",", skiprows=1)[:, 1:]
    t, R = lissajous_3d()
    assert np.all(worst_pct(simulate_dynamic(cascade(), U), R) < 0.02)
    first = (tmp_path / "cmd.csv").read_bytes()
    assert _run("compensate", params, "-r", ref, "--export", tmp_path / "cmd.csv").exit_code == 0
    assert (tmp_path / "cmd.csv").read_bytes() == first  # the same inputs give the same bytes
    _one_line_refusal(_run("compensate", params, "--export-c", tmp_path / "c"), "not exported as C")
    assert not (tmp_path / "c").exists()


def test_a_run_needs_a_rig_at_the_models_rate(tmp_path):
    params, ref = _files(tmp_path, cascade())
    text = rig_text(HYST.D, HYST.A, HYST.B, HYST.Gamma, inputs=NAMES, outputs=NAMES, name="static-5k")
    (tmp_path / "rig10k.toml").write_text(text)
    _one_line_refusal(_run("compensate", params, "-r", ref, "--rig", tmp_path / "rig10k.toml", "-o",
                           tmp_path / "run.mcap"), "samples at 10000 Hz, the model's dynamics at 5000 Hz")
    assert not (tmp_path / "run.mcap").exists()
    # a static rig at the model's rate: allowed (it simulates another plant), the commands are the model's
    (tmp_path / "rig5k.toml").write_text(text.replace("sample_rate_hz = 10000.0", "sample_rate_hz = 5000.0"))
    res = _run("compensate", params, "-r", ref, "--rig", tmp_path / "rig5k.toml", "-q", "-o", tmp_path / "run.mcap")
    assert res.exit_code == 0 and "2 runs, 0 saturated samples" in res.stdout, res.output
    rig = parse_rig((tmp_path / "rig5k.toml").read_text())
    t, R = lissajous_3d(0.1)
    from mbwpipe.references import Reference

    run = run_log_dynamic(cascade(), [Reference("liss", t, R)], rig, CompensateOptions(), baseline="linear")
    assert [e.name for e in run.experiments] == ["liss", "liss.linear"]
    np.testing.assert_array_equal(run.experiment("liss").U, feedforward_dynamic(cascade(), t, R).U)
