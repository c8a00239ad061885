"""Input paths (mbwpipe.paths): turning points, path-based decimation, external-loop selection."""

from __future__ import annotations

import numpy as np
import pytest

from mbwpipe import BoucWenParams, simulate
from mbwpipe.paths import decimate_path, external_loops, turning_points
from mbwpipe.protocols import triangle


def test_turning_points_of_a_triangle_are_its_apexes():
    # ±200 V at 0.4 Hz sampled at 1 kHz: apexes every 1.25 s from 0.625 s, on samples; the end is not a turn
    t = np.arange(6251) / 1e3
    x = triangle(t, amplitude=200.0, frequency_hz=0.4)
    np.testing.assert_array_equal(turning_points(x, threshold=5.0), [625, 1875, 3125, 4375, 5625])


def test_turning_points_ignore_retreats_below_the_threshold():
    x = np.array([0.0, 10.0, 7.0, 20.0, 0.0])  # a 3 V retreat at sample 1 on the way up to 20 V
    np.testing.assert_array_equal(turning_points(x, threshold=5.0), [3])
    np.testing.assert_array_equal(turning_points(x, threshold=2.0), [1, 2, 3])
    assert turning_points(np.full(10, 3.0), threshold=0.1).size == 0  # never moves
    assert turning_points(np.linspace(0, 1, 10), threshold=0.1).size == 0  # monotonic


def test_turning_points_survive_noise_below_the_threshold():
    t = np.arange(6251) / 1e3
    x = triangle(t, amplitude=200.0, frequency_hz=0.4) + np.random.default_rng(0).uniform(-0.5, 0.5, t.size)
    turns = turning_points(x, threshold=5.0)
    assert turns.size == 5
    assert np.all(np.abs(turns - [625, 1875, 3125, 4375, 5625]) <= 5)
    for q in turns:  # each is the extreme of its neighbourhood
        window = x[max(q - 50, 0):q + 51]
        assert x[q] in (window.max(), window.min())


def random_path(N=4000, k=3, seed=0):
    """A random walk in k inputs (V) with holds: some samples move nothing, some move one input, some all."""
    rng = np.random.default_rng(seed)
    steps = rng.normal(0.0, 0.3, (N, k)) * (rng.uniform(size=(N, k)) < 0.6)
    steps[1000:1500] = 0.0  # a hold
    return np.cumsum(steps, axis=0)


def test_decimate_path_keeps_ends_and_every_turning_point():
    U = random_path()
    step = 0.5
    keep = decimate_path(U, step_v=step)
    assert keep[0] == 0 and keep[-1] == U.shape[0] - 1
    assert np.all(np.diff(keep) > 0)  # sorted, unique
    for j in range(U.shape[1]):
        missing = set(turning_points(U[:, j], threshold=step).tolist()) - set(keep.tolist())
        assert not missing, f"turning points of input {j} dropped: {sorted(missing)[:5]}"


def test_decimate_path_spacing_along_the_l1_path():
    U = random_path(seed=1)
    step = 0.5
    keep = decimate_path(U, step_v=step)
    dist = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(U, axis=0)).sum(axis=1))])  # L1 path length, V
    largest_step = float(np.abs(np.diff(U, axis=0)).sum(axis=1).max())
    assert np.diff(dist[keep]).max() <= step + largest_step + 1e-12  # no gap longer than a step of path
    # every kept sample is an end, a turning point, or step_v of path after the last path-kept sample
    turns = set(np.concatenate([turning_points(U[:, j], threshold=step) for j in range(U.shape[1])]).tolist())
    by_path = [q for q in keep[1:-1] if q not in turns]
    assert np.diff(dist[by_path]).min() >= step - 1e-12
    assert len(keep) < 0.6 * U.shape[0]  # it does decimate
    assert not np.any((keep > 1000) & (keep < 1500)), "samples kept inside a hold"


def test_decimate_path_without_step_keeps_everything():
    U = random_path(N=100)
    np.testing.assert_array_equal(decimate_path(U, step_v=0.0), np.arange(100))


def test_decimating_a_piecewise_linear_path_does_not_change_the_model_output():
    # triangles have their vertices at the turning points, which are kept: the decimated polyline is the same
    # path, so the rate-independent model gives the same output at the kept samples
    # 3 outputs, 2 inputs (the third state, driven but not fed back, rides along)
    p = BoucWenParams(D=[[0.16, 0.01], [-0.02, 0.18], [0.01, -0.015]], A=[[0.06, 0.004], [-0.01, 0.07], [0.003, 0.002]],
                      B=[[0.007, 0.0003], [-0.0002, 0.005], [0.0004, -0.0003]],
                      Gamma=[[0.0015, -0.0001], [0.0001, -0.0004], [0.0002, 0.0001]])
    t = np.arange(10001) / 1e3
    U = np.column_stack([triangle(t, amplitude=200.0, frequency_hz=0.4), triangle(t, amplitude=120.0,
                                                                                  frequency_hz=0.5)])
    keep = decimate_path(U, step_v=20.0)  # 0.56 V of L1 path per sample: about one sample in 36 kept
    assert len(keep) < 0.05 * len(t)
    np.testing.assert_allclose(simulate(p, U[keep]), simulate(p, U)[keep], rtol=0, atol=1e-9)


def one_input_loop(amplitude_v, frequency_hz, k=2, j=0, rate_hz=1e3, periods=2):
    t = np.arange(int(periods / frequency_hz * rate_hz) + 1) / rate_hz
    U = np.zeros((t.size, k))
    U[:, j] = triangle(t, amplitude=amplitude_v, frequency_hz=frequency_hz)
    return t, U


def test_external_loops_keep_the_large_slow_loops():
    items = {
        "big_slow": one_input_loop(200.0, 0.4),
        "big_fast": one_input_loop(200.0, 10.0),  # 25x the slowest rate: dynamics, not hysteresis
        "small": one_input_loop(100.0, 0.8),  # internal loop (below 90 % of the peak), as fast as big_slow in V/s
        "near_big": one_input_loop(190.0, 0.6),  # 95 % of the peak, 1.4x the slowest rate
        "other_input": one_input_loop(200.0, 0.4, j=1),  # input 0 at rest
    }
    names = list(items)
    assert external_loops(names, 0, items.__getitem__) == ["big_slow", "near_big"]
    assert external_loops(names, 0, items.__getitem__, within=0.4) == ["big_slow", "small", "near_big"]
    assert external_loops(names, 1, items.__getitem__) == ["other_input"]
    assert external_loops([], 0, items.__getitem__) == []


@pytest.mark.parametrize("step", [0.1, 2.0])
def test_decimate_path_on_a_ramp_keeps_one_sample_per_step(step):
    U = np.linspace(0.0, 100.0, 10001)[:, None]  # 0.01 V per sample, no turning point
    keep = decimate_path(U, step_v=step)
    # kept samples are at least step_v apart and less than step_v plus one sample's 0.01 V
    gaps = np.diff(U[keep[:-1], 0])
    assert gaps.min() >= step - 1e-9 and gaps.max() < step + 0.01 + 1e-9
    assert 100.0 / (step + 0.01) <= len(keep) <= 100.0 / step + 2
