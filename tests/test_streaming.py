"""The streaming compensator: the dynamics inverse, the augmented loop per sample, and the offline export."""

from __future__ import annotations

import numpy as np
import pytest

from mbwpipe import _preview
from mbwpipe.augmented import build_augmented, simulate_augmented
from mbwpipe.compensate import CompensateOptions, Streaming, feedforward
from mbwpipe.errors import InputError
from mbwpipe.formats.rig import parse_rig
from mbwpipe.references import fast
from mbwpipe.rig import SimulatedRig

from .conftest import ROOT

# every effect the compensator inverts, in forms other than the realistic rig's: pure modes (zeros near -1:
# a preview of 2 samples), a second mode in parallel, creep on the input and on the output, quadratic and
# cubic even parts, the amplifiers' lag
EFFECTS = (
    {"type": "creep", "axes": ["x", "y"], "gain_per_decade": 0.02, "time_constants_s": [0.01, 0.1, 1.0]},
    {"type": "asymmetry", "axes": ["x", "y", "z"], "even_fraction": [0.05, 0.04, 0.08]},
    {"type": "creep", "axes": ["z"], "driver": "output", "gain_per_decade": 0.03, "time_constants_s": [0.05, 0.5]},
    {"type": "asymmetry", "axes": ["y"], "even_fraction": 0.03, "driver": "output", "power": 3},
    {"type": "dynamics", "axes": ["x", "y"], "mode_hz": [600.0, 900.0], "damping": 0.03, "amplifier_hz": 2500.0,
     "mode2_hz": [0.0, 2200.0], "weight2": [0.0, 0.2]},
)


@pytest.fixture(scope="module")
def model():
    text = (ROOT / "mbwpipe" / "rigs" / "pt230_94_ideal.toml").read_text()
    return parse_rig(text).params


def test_mode_polynomials_are_the_effects_filter():
    dt = 1e-4
    x = np.random.default_rng(3).normal(size=400).cumsum()
    b, a = _preview.mode_polynomials(700.0, 0.03, dt)
    from scipy.signal import lfilter

    from mbwpipe._filters import second_order

    # the filter starts at rest at x[0]: subtract it and compare the deviations
    np.testing.assert_allclose(lfilter(b, a, x - x[0]) + x[0], second_order(x, dt, 700.0, 0.03), atol=1e-9)


def test_preview_inverse_of_a_pure_mode_tracks_to_fourth_order():
    """ZPETC of the zero near -1 plus the gain correction: G (G^-1 r) = r up to O(w^4)."""
    dt = 1e-4
    num, den = _preview.axis_transfer([(373.0, 0.02, 1.0)], 0.0, dt)
    inv = _preview.invert(num, den)
    assert inv.preview == 2  # one zero near -1 (not inverted causally), plus the gain correction
    from scipy.signal import lfilter

    t = np.arange(4000) * dt
    errs = []
    for f in (50.0, 100.0):
        r = np.sin(2 * np.pi * f * t) * np.sin(np.pi * t / t[-1]) ** 2  # smooth start and end
        rp = np.concatenate([[r[0]], r, np.zeros(inv.preview)])
        v = np.convolve(rp, inv.fir[::-1], mode="valid")
        rs = lfilter(inv.num, inv.den, v)
        errs.append(np.max(np.abs(lfilter(num, den, rs) - r)))
    assert errs[1] < 1e-4
    assert 8 < errs[1] / errs[0] < 40  # fourth order in the frequency (16 for w^4), not second (4)


def test_streaming_equals_the_offline_export_and_blocks_equal_steps(model):
    rate = 10_000.0
    refs = fast(model, rate_hz=rate, duration_s=0.05)
    opts = CompensateOptions(compensator="augmented", effects=EFFECTS, limit_v=250.0)
    for ref in refs:
        cmd = feedforward(model, ref.t, ref.R, opts)
        comp = Streaming(model, EFFECTS, sample_rate_hz=rate, options=opts)
        L = comp.preview
        assert L == 2
        steps = np.array([comp.step(r) for r in ref.R])
        steps = np.concatenate([steps, comp.flush()])
        np.testing.assert_array_equal(steps[:L], 0.0)  # nothing due in the first L samples
        assert np.max(np.abs(steps[L:] - cmd.U)) <= 1e-9
        # blocks of any size carry the same states
        comp.reset()
        parts = [comp.block(ref.R[i:i + 37]) for i in range(0, ref.R.shape[0], 37)] + [comp.flush()]
        np.testing.assert_array_equal(np.concatenate(parts), steps)
        assert comp.stats["commands"] == ref.R.shape[0] and comp.stats["unconverged"] == 0


def test_the_compensator_inverts_its_own_model_at_scan_rates(model):
    """The augmented model driven by the exported commands follows the 100 Hz Lissajous and the raster line."""
    rate = 10_000.0
    opts = CompensateOptions(compensator="augmented", effects=EFFECTS, limit_v=250.0)
    # the model as the compensator sees it: the modes last (as diagnose writes them)
    for ref in fast(model, rate_hz=rate, duration_s=0.2):
        cmd = feedforward(model, ref.t, ref.R, opts)
        Y = simulate_augmented(model, EFFECTS, ref.t, cmd.U)
        rng = np.ptp(ref.R[:, 0])
        assert np.sqrt(np.mean((Y - ref.R) ** 2)) < 1e-5 * rng  # the ZPETC gain error, O(w^4)
        classical = feedforward(model, ref.t, ref.R, CompensateOptions(limit_v=250.0))
        Yc = simulate_augmented(model, EFFECTS, ref.t, classical.U)
        assert np.sqrt(np.mean((Yc - ref.R) ** 2)) > 0.005 * rng  # what the effects cost uncompensated


def rig_with(tables):
    """The ideal rig's text with these ``[[effects]]`` tables, in this order."""
    body = "\n".join(
        "[[effects]]\n" + "\n".join(f"{k} = {v!r}".replace("'", '"') for k, v in t.items()) for t in tables)
    return (ROOT / "mbwpipe" / "rigs" / "pt230_94_ideal.toml").read_text() + "\n" + body


def test_a_simulated_rig_driven_sample_by_sample(model):
    """A real-time loop: each reference sample in, the command out, onto the rig (the commands delayed by L)."""
    tables = EFFECTS[:2] + EFFECTS[4:]
    rig = SimulatedRig(parse_rig(rig_with(tables)))
    rate = 10_000.0
    ref = fast(model, rate_hz=rate, duration_s=0.2)[0]
    comp = Streaming(model, tables, sample_rate_hz=rate, options=CompensateOptions(limit_v=250.0))
    U = np.empty((ref.R.shape[0], model.n_inputs))
    for q, r in enumerate(ref.R):  # the board's loop: one sample in, one command out
        U[q] = comp.step(r)
    L = comp.preview
    y = rig.run(ref.t, U, rng=np.random.default_rng(0)).Y
    err = y[L:] - ref.R[:-L]  # the output follows the reference L samples late
    assert np.sqrt(np.mean(err[:, :2] ** 2)) < 0.003 * 30.0  # 0.3 % of the 30 µm range (no noise here)
    cls = feedforward(model, ref.t, ref.R, CompensateOptions(limit_v=250.0))
    e_cls = rig.run(ref.t, cls.U, rng=np.random.default_rng(0)).Y - ref.R
    assert np.sqrt(np.mean(err[:, :2] ** 2)) < np.sqrt(np.mean(e_cls[:, :2] ** 2)) / 3


# the realistic rig's order: the modes filter the core only, creep and asymmetry are added after them
MODE_FIRST = (EFFECTS[4], EFFECTS[0], EFFECTS[1])


def test_stages_after_the_modes_take_a_second_pass(model):
    """Dynamics listed before creep and asymmetry: pass 2 runs on r + (G - 1) E1, so that G w + E = r."""
    rig = SimulatedRig(parse_rig(rig_with(MODE_FIRST)))
    ref = fast(model, duration_s=0.2)[0]

    def rms(tables):
        cmd = feedforward(model, ref.t, ref.R, CompensateOptions(compensator="augmented", effects=tables,
                                                                 limit_v=250.0))
        y = rig.run(ref.t, cmd.U, rng=np.random.default_rng(0)).Y
        return float(np.sqrt(np.mean((y - ref.R)[:, :2] ** 2))), cmd

    two_pass, cmd = rms(MODE_FIRST)
    modes_last, _ = rms((EFFECTS[0], EFFECTS[1], EFFECTS[4]))  # the same effects, the modes taken last
    assert "second pass" in cmd.info["dynamics_inverse"] and cmd.info["preview_samples"] == 4
    assert two_pass < 0.001 * 30.0 and two_pass < modes_last / 5
    # the stream carries both passes: steps, blocks and the offline export agree
    comp = Streaming(model, MODE_FIRST, sample_rate_hz=1e4, options=CompensateOptions(limit_v=250.0))
    steps = np.concatenate([np.array([comp.step(r) for r in ref.R]), comp.flush()])
    comp.reset()
    blocks = np.concatenate([comp.block(ref.R[i:i + 53]) for i in range(0, ref.R.shape[0], 53)] + [comp.flush()])
    np.testing.assert_array_equal(steps, blocks)
    assert np.max(np.abs(steps[4:] - cmd.U)) <= 1e-9


def test_bandwidth_saturation_is_reported_not_silent(model):
    """A reference faster than the amplifier can follow within its limit: counted, commands within the limit."""
    rate = 10_000.0
    t = np.arange(2001) / rate
    R = np.zeros((t.size, 3))
    R[:, 0] = 15.0 * np.sin(2 * np.pi * 300 * t)  # ~110 V at the core; the 100 Hz amplifier needs 3x that
    slow = ({"type": "dynamics", "axes": ["x"], "mode_hz": 0.0, "amplifier_hz": 100.0},)
    opts = CompensateOptions(compensator="augmented", effects=slow, limit_v=250.0)
    cmd = feedforward(model, t, R, opts)
    assert cmd.info["n_bandwidth_saturated"] > 0 and cmd.n_saturated >= cmd.info["n_bandwidth_saturated"]
    assert np.max(np.abs(cmd.U)) <= 250.0
    with pytest.raises(InputError, match="amplifier limits"):
        feedforward(model, t, R, CompensateOptions(**{**opts.__dict__, "stop_on_saturation": True}))


def test_streaming_from_a_parameter_file(model, tmp_path):
    from mbwpipe.formats.params import ParamsFile, save_params

    save_params(tmp_path / "aug.json", ParamsFile(model, effects=EFFECTS))
    save_params(tmp_path / "plain.json", model)
    aug = Streaming.from_file(tmp_path / "aug.json", sample_rate_hz=1e4)
    plain = Streaming.from_file(tmp_path / "plain.json", sample_rate_hz=1e4)
    assert aug.preview == 2 and plain.preview == 0 and aug.delay_s == pytest.approx(2e-4)
    assert set(aug.layout.info["inverted"]) == {"creep", "asymmetry", "dynamics"} and plain.layout.info["inverted"] == []


def test_streaming_refuses_bad_blocks_and_two_dynamics_tables(model):
    comp = Streaming(model, EFFECTS, sample_rate_hz=1e4)
    with pytest.raises(InputError, match=r"\(b, 3\)"):
        comp.block(np.zeros((4, 2)))
    with pytest.raises(InputError, match="one dynamics table"):
        Streaming(model, EFFECTS + (EFFECTS[4],), sample_rate_hz=1e4)
    with pytest.raises(InputError, match="sample rate"):
        Streaming(model, EFFECTS, sample_rate_hz=0.0)
    t = np.cumsum(np.r_[0.0, np.full(99, 1e-4)]) ** 1.2  # a stretched grid
    with pytest.raises(InputError, match="uniform time grid"):
        feedforward(model, t, np.zeros((100, 3)), CompensateOptions(compensator="augmented", effects=EFFECTS))
    # the effects' own checks come through
    with pytest.raises(InputError, match="augmented model"):
        Streaming(model, ({"type": "creep", "axes": ["w"]},), sample_rate_hz=1e4)


def test_the_layouts_dynamics_match_the_built_effect(model):
    """The inverse is built from the effect build_augmented makes (defaults, modes above Nyquist left out)."""
    fx = build_augmented(model, EFFECTS, sample_rate_hz=1e4)
    dyn = [e for e in fx if e.name == "dynamics"][0]
    inv = _preview.dynamics_inverses(dyn, 3, 1e-4)
    assert inv[2] is _preview.IDENTITY and inv[0].order >= 2 and inv[1].order >= 4
    # at 2 kHz the 2.2 kHz mode is above Nyquist: left out, and a pure 900 Hz mode with 20 % straight remains
    fx2 = build_augmented(model, EFFECTS, sample_rate_hz=2e3)
    inv2 = _preview.dynamics_inverses([e for e in fx2 if e.name == "dynamics"][0], 3, 5e-4)
    assert inv2[1].order == 2
