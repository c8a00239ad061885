"""The compiled filters of the rig's effects (mbwpipe._filters) against their closed-form responses."""

from __future__ import annotations

import numpy as np
import pytest

from mbwpipe._filters import add_first_order_bank, first_order, play, second_order


def step_response_second_order(t, f0_hz, zeta):
    """Unit step response of ``y'' + 2 zeta w y' + w^2 y = w^2`` from rest (underdamped), t in s."""
    w = 2 * np.pi * f0_hz
    wd = w * np.sqrt(1 - zeta**2)
    return 1 - np.exp(-zeta * w * t) * (np.cos(wd * t) + zeta * w / wd * np.sin(wd * t))


def test_first_order_step_response_is_exact_on_uneven_times():
    # a unit input from the first sample on: y(t) = 1 - exp(-(t - t0) / tau), whatever the spacing of the samples
    t = 2.0 + np.cumsum(np.random.default_rng(0).uniform(1e-4, 5e-3, 400))
    tau = 0.05
    y = first_order(np.ones_like(t), t, tau)
    np.testing.assert_allclose(y, 1 - np.exp(-(t - t[0]) / tau), rtol=0, atol=1e-14)
    assert y[0] == 0.0  # y(0) = 0


def test_first_order_holds_each_sample_over_the_interval_before_it():
    # x[q] is the input over (t[q-1], t[q]]: a step at sample 5 starts the exponential from t[4]
    t = np.arange(20) * 1e-3
    x = np.where(np.arange(20) >= 5, 2.0, 0.0)
    y = first_order(x, t, 4e-3)
    np.testing.assert_array_equal(y[:5], 0.0)
    np.testing.assert_allclose(y[5:], 2.0 * (1 - np.exp(-(t[5:] - t[4]) / 4e-3)), rtol=0, atol=1e-14)


def test_first_order_is_linear_and_has_unit_dc_gain():
    t = np.arange(5000) * 1e-4
    rng = np.random.default_rng(1)
    x, z = rng.normal(size=t.size), rng.normal(size=t.size)
    tau = 2e-3
    np.testing.assert_allclose(first_order(2 * x - 3 * z, t, tau), 2 * first_order(x, t, tau) - 3 * first_order(z, t, tau),
                               rtol=0, atol=1e-12)
    # a constant input settles on itself (0.5 s = 250 time constants)
    assert first_order(np.full(t.size, 7.0), t, tau)[-1] == pytest.approx(7.0, abs=1e-12)


def test_first_order_with_zero_time_constant_passes_the_input_through():
    t = np.arange(50) * 1e-3
    x = np.random.default_rng(2).normal(size=50)
    np.testing.assert_array_equal(first_order(x, t, 0.0), x)


def test_a_bank_adds_the_same_numbers_as_its_filters_one_by_one():
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.choice([1e-3, 1e-3, 2e-3], size=3000))  # a grid with jumps (the decay factor recomputed)
    x = np.cumsum(rng.normal(size=t.size))
    taus = np.array([0.01, 0.1, 1.0, 0.0, 10.0])  # 0: that element passes x
    w = rng.uniform(0.0, 0.05, taus.size)
    Y = rng.normal(size=(t.size, 2))
    want = Y.copy()
    for tau, wl in zip(taus, w):
        want[:, 1] += wl * first_order(x, t, tau)
    got = Y.copy()
    add_first_order_bank(x, t, taus, w, got[:, 1])  # a strided column, added to in place
    assert got.tobytes() == want.tobytes()


@pytest.mark.parametrize("f0_hz,zeta", [(1000.0, 0.02), (50.0, 0.5), (300.0, 0.9)])
def test_second_order_step_response_is_exact(f0_hz, zeta):
    # x[0] = 0 then 1: x[q] is held over the step ending at sample q, so y[q] is the step response at q dt
    dt = 1e-4
    x = np.ones(3000)
    x[0] = 0.0
    y = second_order(x, dt, f0_hz, zeta)
    t = np.arange(x.size) * dt
    np.testing.assert_allclose(y, step_response_second_order(t, f0_hz, zeta), rtol=0, atol=1e-12)


def test_second_order_overshoot_and_unit_dc_gain():
    # the lightly damped mode overshoots by exp(-zeta pi / sqrt(1 - zeta^2)) and settles on the input (unit DC gain)
    dt, f0, zeta = 1e-6, 1000.0, 0.05
    x = np.full(200_000, 3.0)  # 0.2 s: 200 periods of the mode
    x[0] = 0.0
    y = second_order(x, dt, f0, zeta)
    overshoot = np.exp(-zeta * np.pi / np.sqrt(1 - zeta**2))
    assert y.max() == pytest.approx(3.0 * (1 + overshoot), rel=1e-5)  # the peak falls between samples
    assert y[-1] == pytest.approx(3.0, abs=1e-12)  # the transient has decayed by exp(-63)


def test_second_order_starts_at_rest_on_the_first_sample():
    # a constant input is an equilibrium: the output is that constant from the first sample on, no transient
    y = second_order(np.full(1000, -4.5), 1e-4, 800.0, 0.02)
    np.testing.assert_allclose(y, -4.5, rtol=0, atol=1e-12)


def test_play_operator_on_a_triangle():
    # half width 0.2 on 0 -> 1 -> 0 -> -1: the output waits at 0 until the input has moved 0.2, then follows
    # 0.2 behind; on the way back it holds 0.8 until the input has come down 0.4 (the full width)
    up = np.linspace(0.0, 1.0, 101)
    x = np.concatenate([up, up[::-1][1:], -up[1:]])
    y = play(x, 0.2)
    expected = np.concatenate([np.maximum(up - 0.2, 0.0), np.minimum(up[::-1][1:] + 0.2, 0.8),
                               np.minimum(-up[1:] + 0.2, 0.8)])
    np.testing.assert_allclose(y, expected, rtol=0, atol=1e-12)
    assert np.all(np.abs(y - x) <= 0.2 + 1e-12)  # never more than the half width from the input


def test_play_operator_limits():
    x = np.random.default_rng(3).normal(size=500)
    np.testing.assert_array_equal(play(x, 0.0), x)  # no backlash: the identity
    np.testing.assert_array_equal(play(x, 1e3), np.full_like(x, x[0]))  # wider than the input: stuck at the start
