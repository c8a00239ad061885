"""Characterisation protocols (mbwpipe.protocols): waveforms, suites, determinism and voltage limits."""

from __future__ import annotations

import numpy as np
import pytest

from mbwpipe.errors import InputError
from mbwpipe.protocols import (
    MULTI_FREQUENCIES_HZ,
    MULTISINE_RAMP_S,
    MULTISINE_TONES,
    ORTHOGONAL_PERIOD_SAMPLES,
    ORTHOGONAL_SEED,
    SUITE_VERSION,
    SUITES,
    Drive,
    ExperimentSpec,
    get_suite,
    multisine,
    multisine_bins,
    orthogonal_multisines,
    plateau_duration,
    plateaus,
    sine,
    triangle,
    unipolar_sine,
    unipolar_triangle,
)

RIG_RATE_HZ = 1000.0  # the suites' experiments sampled at 1 kHz where they leave the rate to the rig: fast enough
XYZ = ("x", "y", "z")


def test_triangle_known_values():
    # period 2.5 s: 0 V, up to +A at T/4, 0 at T/2, -A at 3T/4, 0 at T; linear in between
    t = np.array([0.0, 0.3125, 0.625, 1.25, 1.875, 2.5, 2.5 + 0.625])
    np.testing.assert_allclose(triangle(t, amplitude=200.0, frequency_hz=0.4),
                               [0.0, 100.0, 200.0, 0.0, -200.0, 0.0, 200.0], rtol=0, atol=1e-12)
    dense = triangle(np.linspace(0, 2.5, 10001), amplitude=200.0, frequency_hz=0.4)
    assert np.abs(dense).max() == pytest.approx(200.0) and np.ptp(np.abs(np.diff(dense))) < 1e-9  # one slope


def test_sine_known_values():
    t = np.array([0.0, 0.625, 1.25, 1.875])
    np.testing.assert_allclose(sine(t, amplitude=150.0, frequency_hz=0.4), [0.0, 150.0, 0.0, -150.0], atol=1e-12)


@pytest.mark.parametrize("wave", [unipolar_triangle, unipolar_sine])
def test_unipolar_waveforms_stay_between_zero_and_the_amplitude(wave):
    t = np.linspace(0.0, 7.5, 30001)  # 3 periods at 0.4 Hz
    u = wave(t, amplitude=200.0, frequency_hz=0.4)
    assert u[0] == pytest.approx(0.0, abs=1e-12) and u[1] > 0  # starts at 0 V going up
    assert u.min() >= -1e-12 and u.max() == pytest.approx(200.0)
    np.testing.assert_allclose(wave(np.array([1.25, 2.5]), amplitude=200.0, frequency_hz=0.4), [200.0, 0.0],
                               atol=1e-12)  # top at half a period, back at 0 V after one


def test_multisine_is_deterministic_in_its_seed():
    t = np.arange(0.0, 10.5, 1e-3)
    a = multisine(t, amplitude=200.0, frequency_hz=0.1, phase_seed=7)
    np.testing.assert_array_equal(a, multisine(t, amplitude=200.0, frequency_hz=0.1, phase_seed=7))
    b = multisine(t, amplitude=200.0, frequency_hz=0.1, phase_seed=8)
    assert np.abs(a - b).max() > 10.0


def test_multisine_peak_ramp_and_tones():
    f, amp = 0.1, 200.0
    rate = 1000.0
    t = np.arange(int((MULTISINE_RAMP_S + 1 / f) * rate)) / rate  # the ramp and one base period
    u = multisine(t, amplitude=amp, frequency_hz=f, phase_seed=3)
    body = u[t >= MULTISINE_RAMP_S]
    assert np.abs(body).max() == pytest.approx(amp, rel=1e-3)  # peak over a base period: the amplitude
    assert np.abs(u).max() <= amp * (1 + 1e-3)
    # the ramp: linear from 0 V to the multisine's first value, reached without a jump
    ramp = u[t < MULTISINE_RAMP_S]
    assert u[0] == 0.0
    np.testing.assert_allclose(np.diff(ramp), np.diff(ramp)[0], rtol=1e-9, atol=1e-12)
    assert abs(body[0] - ramp[-1]) <= 2 * abs(np.diff(ramp)[0]) + 1e-12
    # the spectrum of one base period: tones at 1..MULTISINE_TONES x f only
    spectrum = np.abs(np.fft.rfft(body[: int(rate / f)]))
    tones = np.arange(1, MULTISINE_TONES + 1)
    assert spectrum[tones].min() > 1e3 * np.delete(spectrum, tones).max()


def test_plateaus_hold_and_ramp():
    levels, hold, ramp = (0.0, 150.0, -150.0, 0.0), 2.0, 100.0
    total = plateau_duration(levels, hold, ramp)
    assert total == pytest.approx(4 * 2.0 + (150 + 300 + 150) / 100.0)
    t = np.linspace(0.0, total, 14001)
    u = plateaus(t, levels_v=levels, hold_s=hold, ramp_v_per_s=ramp)
    assert u[0] == 0.0 and u[-1] == 0.0
    assert np.abs(np.diff(u) / np.diff(t)).max() == pytest.approx(ramp, rel=1e-6)  # ramps at ramp_v_per_s
    # each level held for hold_s: 150 V from 3.5 s (2 s at 0 V, 1.5 s ramp) to 5.5 s
    inside = (t >= 3.5 + 1e-6) & (t <= 5.5 - 1e-6)
    np.testing.assert_allclose(u[inside], 150.0)


def test_drive_dispatch_and_unknown_shape():
    t = np.linspace(0, 1, 11)
    np.testing.assert_array_equal(Drive(0, "sine", 5.0, 2.0)(t), sine(t, amplitude=5.0, frequency_hz=2.0))
    d = Drive(0, "plateaus", 10.0, hold_s=0.1, ramp_v_per_s=100.0)
    assert d.levels_v == (0.0, 10.0, -10.0, 0.0)
    with pytest.raises(InputError, match="unknown waveform shape"):
        Drive(0, "square", 1.0, 1.0)(t)


def test_experiment_command_shapes_and_times():
    spec = ExperimentSpec("e", "major", 2.5, (Drive(1, "triangle", 100.0, 0.4),))
    t, U = spec.command(3, 1e4)
    assert t.shape == (25001,) and U.shape == (25001, 3)
    np.testing.assert_allclose(t, np.arange(25001) / 1e4)
    assert np.all(U[:, [0, 2]] == 0.0)  # the inputs not driven stay at 0 V
    np.testing.assert_array_equal(U[:, 1], triangle(t, amplitude=100.0, frequency_hz=0.4))
    # an experiment's own sample rate overrides the rig's
    t2, _ = ExperimentSpec("h", "hold", 1.0, (), sample_rate_hz=1000.0).command(3, 1e4)
    assert t2.size == 1001 and t2[1] == pytest.approx(1e-3)


def test_paper_suite_protocol():
    suite = get_suite("paper", XYZ)
    assert [s.name for s in suite] == ["major_x", "major_y", "major_z", "minor_x", "minor_y", "minor_z", "multi_u"]
    for spec in suite:
        t, U = spec.command(3, RIG_RATE_HZ)
        peak = np.abs(U).max(axis=0)
        if spec.kind == "multi":
            assert spec.duration_s == 10.0
            np.testing.assert_allclose(peak, 150.0, rtol=1e-3)  # 0.75 x 200 V on every input
            freqs = [d.frequency_hz for d in spec.drives]
            assert freqs == list(MULTI_FREQUENCIES_HZ[:3])
        else:
            j = XYZ.index(spec.name.split("_")[1])
            assert spec.duration_s == pytest.approx(7.5)  # 3 periods at 0.4 Hz
            assert np.count_nonzero(peak) == 1 and peak[j] == pytest.approx(200.0 if spec.kind == "major" else 100.0)
    assert [s.name for s in get_suite("paper", ("x",))] == ["major_x", "minor_x"]  # one input: no multi_u


def test_standard_suite_adds_holds_and_fast_triangles():
    suite = get_suite("standard", ("x", "y"), amplitude_v=100.0)
    names = [s.name for s in suite]
    assert names == ["major_x", "major_y", "minor_x", "minor_y", "hold_x", "hold_y", "fast10_x", "fast10_y",
                     "fast40_x", "fast40_y", "multi_u"]
    hold = suite[names.index("hold_y")]
    assert hold.sample_rate_hz == 1000.0
    t, U = hold.command(2, 1e4)
    assert np.all(U[:, 0] == 0.0) and np.abs(U[:, 1]).max() == pytest.approx(75.0)
    assert t[-1] == pytest.approx(4 * 20.0 + 300.0 / 400.0)
    fast = suite[names.index("fast40_x")]
    assert fast.drives[0].frequency_hz == 40.0 and fast.duration_s == pytest.approx(0.5)


@pytest.mark.parametrize("name", sorted(SUITES))
@pytest.mark.parametrize("amplitude", [200.0, 60.0])
def test_every_suite_respects_its_amplitude_and_starts_at_zero_going_up(name, amplitude):
    """Every command within ±amplitude V, at 0 V on the first sample, and first moving up (module docstring);
    a periodic experiment starts where its period does."""
    for spec in get_suite(name, XYZ, amplitude_v=amplitude):
        t, U = spec.command(3, RIG_RATE_HZ)
        assert U.shape == (t.size, 3) and np.all(np.isfinite(U))
        assert np.abs(U).max() <= amplitude * (1 + 1e-3), spec.name
        if spec.period_samples:
            continue
        assert np.all(U[0] == 0.0), spec.name
        for d in spec.drives:  # going up: the first voltage off 0 V is positive (a multisine ramps to its start)
            u = U[:, d.input_index]
            first = u[np.flatnonzero(u)[0]]
            assert first > 0.0 or d.shape == "multisine", (spec.name, d.input_index)
        if name == "unipolar":
            assert U.min() >= -1e-12, spec.name


def test_multisine_suite_moves_every_input_with_distinct_seeded_phases():
    suite = get_suite("multisine", XYZ)
    assert [s.name for s in suite] == ["ms1", "ms2", "ms3"]
    seeds = [d.phase_seed for s in suite for d in s.drives]
    assert seeds == [100, 101, 102, 200, 201, 202, 300, 301, 302]
    t, U = suite[0].command(3, RIG_RATE_HZ)
    assert t[-1] == pytest.approx(10.0 + MULTISINE_RAMP_S)
    assert np.all(np.ptp(U, axis=0) > 100.0)  # every input moves
    assert np.abs(np.corrcoef(U[t > MULTISINE_RAMP_S].T) - np.eye(3)).max() < 0.5  # different waveforms
    # deterministic: building the suite again gives the same commands
    np.testing.assert_array_equal(get_suite("multisine", XYZ)[0].command(3, RIG_RATE_HZ)[1], U)
    assert suite[0].describe(XYZ)["drives"][1]["phase_seed"] == 101


def test_unipolar_suite_protocol():
    suite = get_suite("unipolar", XYZ, amplitude_v=100.0)
    assert [s.name for s in suite][-1] == "multi_uni"
    by_name = {s.name: s for s in suite}
    _, U = by_name["uni_y"].command(3, RIG_RATE_HZ)
    assert U[:, 1].max() == pytest.approx(100.0) and U[:, 1].min() == pytest.approx(0.0, abs=1e-12)
    _, U = by_name["uni_minor_z"].command(3, RIG_RATE_HZ)
    assert U[:, 2].max() == pytest.approx(50.0)
    _, U = by_name["multi_uni"].command(3, RIG_RATE_HZ)
    np.testing.assert_allclose(U.max(axis=0), 75.0, rtol=1e-3)


def test_describe_records_the_protocol():
    spec = get_suite("paper", XYZ)[0]
    d = spec.describe(XYZ)
    assert d["suite_version"] == SUITE_VERSION and d["duration_s"] == pytest.approx(7.5)
    assert d["drives"] == [{"input": "x", "shape": "triangle", "amplitude_v": 200.0, "frequency_hz": 0.4,
                            "hold_s": 0.0, "ramp_v_per_s": 0.0}]


def test_get_suite_rejects_bad_requests():
    with pytest.raises(InputError, match="unknown suite 'nope'"):
        get_suite("nope", XYZ)
    for amp in (0.0, -5.0, float("nan"), float("inf")):
        with pytest.raises(InputError, match="positive voltage"):
            get_suite("paper", XYZ, amplitude_v=amp)
    too_many = tuple(f"u{j}" for j in range(len(MULTI_FREQUENCIES_HZ) + 1))
    for name in ("paper", "unipolar"):
        with pytest.raises(InputError, match="supports up to"):
            get_suite(name, too_many)


# ---- periodic orthogonal random-phase multisines -----------------------------------------------------------------

def test_orthogonal_multisines_are_orthogonal_flat_periodic_and_seeded():
    k, N, P, R, fs = 3, 512, 3, 6, 1e4
    U = orthogonal_multisines(k, sample_rate_hz=fs, f_min_hz=100.0, f_max_hz=2000.0, rms_v=20.0, realisations=R,
                              period_samples=N, n_periods=P, seed=5)
    assert U.shape == (P * N, k, R)
    periods = U.reshape(P, N, k, R)
    assert np.array_equal(periods[0], periods[1]) and np.array_equal(periods[0], periods[2])  # exactly periodic
    np.testing.assert_allclose(U.std(axis=0), 20.0, rtol=1e-12)  # the RMS of every input and realisation
    lo, hi = multisine_bins(f_min_hz=100.0, f_max_hz=2000.0, sample_rate_hz=fs, period_samples=N)
    assert (lo, hi) == (6, 102)  # 100 Hz is 5.12 bins of 19.53 Hz: the first bin at or above it
    X = np.fft.rfft(periods[0], axis=0)  # (N/2 + 1, k, R)
    on = np.zeros(N // 2 + 1, bool)
    on[lo:hi + 1] = True
    mag = np.abs(X[on])
    np.testing.assert_allclose(mag, mag[0, 0, 0], rtol=1e-9)  # flat: one amplitude at every bin, input, realisation
    assert np.abs(X[~on]).max() < 1e-9 * mag.max()  # nothing elsewhere (DC included)
    # per group of k realisations the input matrix at every excited bin has condition number 1
    groups = X[on].reshape(-1, k, R // k, k).transpose(0, 2, 1, 3)  # (F, group, input, realisation)
    np.testing.assert_allclose(np.linalg.cond(groups), 1.0, rtol=1e-9)
    # the phases are random: different groups, inputs and seeds differ
    assert not np.allclose(U[:, :, 0], U[:, :, k])
    np.testing.assert_array_equal(U, orthogonal_multisines(k, sample_rate_hz=fs, f_min_hz=100.0, f_max_hz=2000.0,
                                                           rms_v=20.0, realisations=R, period_samples=N,
                                                           n_periods=P, seed=5))
    other = orthogonal_multisines(k, sample_rate_hz=fs, f_min_hz=100.0, f_max_hz=2000.0, rms_v=20.0,
                                  realisations=R, period_samples=N, n_periods=P, seed=6)
    assert not np.allclose(U, other)


def test_orthogonal_multisines_give_the_frequency_response_matrix():
    """The robust FRM estimate (mbwpipe._frequency) takes them as they are: a static 3 x 3 gain comes back."""
    from mbwpipe._frequency import estimate_frf

    k, N, P, R = 3, 256, 2, 6
    U = orthogonal_multisines(k, sample_rate_hz=1e3, f_min_hz=1.0, f_max_hz=300.0, rms_v=10.0, realisations=R,
                              period_samples=N, n_periods=P, seed=1)
    G = np.array([[1.0, 0.2, -0.1], [0.05, 0.8, 0.3], [0.0, -0.4, 0.5]])
    u = U.reshape(P, N, k, R).transpose(1, 2, 3, 0)  # (N, k, R, P)
    y = np.einsum("ij,tjrp->tirp", G, u)
    frf = estimate_frf(u, y, fs_hz=1e3)
    assert frf.bins.tolist() == list(range(1, 77)) and frf.n_groups == 2
    np.testing.assert_allclose(frf.G, np.broadcast_to(G, frf.G.shape), atol=1e-12)


def test_orthogonal_multisines_refuse_bad_settings():
    ok = dict(sample_rate_hz=1e4, f_min_hz=10.0, f_max_hz=1e3, rms_v=10.0, realisations=3, period_samples=1024)
    for change, message in [({"realisations": 4}, "multiple of the inputs"), ({"rms_v": 0.0}, "positive voltage"),
                            ({"f_min_hz": 2e3}, "no DFT bin"), ({"f_min_hz": 5001.0, "f_max_hz": 6e3}, "no DFT bin"),
                            ({"period_samples": 2}, "at least 4 samples"), ({"n_periods": 0}, "one period"),
                            ({"seed": -1}, "seed")]:
        with pytest.raises(InputError, match=message):
            orthogonal_multisines(3, **(ok | change))


def test_orthogonal_multisine_suite():
    suite = get_suite("orthogonal_multisine", XYZ, amplitude_v=200.0, sample_rate_hz=1e4)
    names = [s.name for s in suite]
    assert names == [f"ms_{level}_r{i}" for level in (10, 20, 40) for i in range(1, 7)]
    spec = suite[names.index("ms_20_r5")]
    assert spec.kind == "periodic" and spec.sample_rate_hz == 1e4 and spec.period_samples == ORTHOGONAL_PERIOD_SAMPLES
    t, U = spec.command(3, 1e4)
    expected = orthogonal_multisines(3, sample_rate_hz=1e4, f_min_hz=1e4 / 4096, f_max_hz=2e3, rms_v=20.0,
                                     realisations=6, period_samples=4096, n_periods=3, seed=ORTHOGONAL_SEED)
    np.testing.assert_array_equal(U, expected[:, :, 4])
    info = spec.describe(XYZ)
    assert spec.period_samples == 4096 and info["n_periods"] == 3 and t.size == 12288
    assert info["drives"][0] | {"input": "x"} == info["drives"][0] and info["drives"][2]["bins"] == [1, 819]
    # at another rig rate the experiments are at that rate, the band scaled with it (up to a fifth of the rate)
    slow = get_suite("orthogonal_multisine", ("x",), amplitude_v=25.0, sample_rate_hz=1e3)
    assert [s.name for s in slow] == ["ms_1p25_r1", "ms_1p25_r2", "ms_2p5_r1", "ms_2p5_r2", "ms_5_r1", "ms_5_r2"]
    assert slow[0].sample_rate_hz == 1e3 and slow[0].drives[0].bins == (1, 819)
