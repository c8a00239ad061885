"""mbwpipe._periods: the period of a periodic input, found within its noise; none in aperiodic records."""

from __future__ import annotations

import numpy as np
import pytest

from mbwpipe._periods import detect_period, period_candidates
from mbwpipe.errors import InputError

N = 8192


def multisine(P=1024, k=3, noise=0.002, seed=0):
    """N / P periods of a random-phase multisine on k channels; successive periods differ by ``noise`` of the RMS."""
    rng = np.random.default_rng(seed)
    F = np.zeros((P // 2 + 1, k), complex)
    F[1:P // 5] = np.exp(2j * np.pi * rng.random((P // 5 - 1, k)))
    one = np.fft.irfft(F, n=P, axis=0)
    one /= one.std(axis=0)
    return np.tile(one, (N // P, 1)) + noise / np.sqrt(2) * rng.normal(size=(N, k))


def test_candidates_are_the_divisors_with_two_periods_at_least():
    assert period_candidates(8192) == [16, 32, 64, 128, 256, 512, 1024, 2048, 4096]
    assert period_candidates(2000) == [16, 20, 25, 40, 50, 80, 100, 125, 200, 250, 400, 500, 1000]
    assert period_candidates(17) == [] and period_candidates(31) == []


def test_finds_the_period_of_a_noisy_multisine():
    assert detect_period(multisine(P=1024, noise=0.002)) == 1024
    assert detect_period(multisine(P=2048, noise=0.002, seed=1) + 5.0) == 2048  # an offset changes nothing
    assert detect_period(multisine(P=1024, noise=0.05)) == 0  # periods 5 % apart are not one signal


def test_a_constant_channel_is_left_out_but_a_constant_record_has_no_period():
    U = multisine(P=512)
    U[:, 1] = 0.25
    assert detect_period(U) == 512
    assert detect_period(np.full((N, 3), 0.1)) == 0 and detect_period(np.zeros((N, 1))) == 0


@pytest.mark.parametrize("signal", [
    "chirp", "sine of 2.5 periods", "sine of 0.3 periods", "sine of period 1000.5", "white noise", "ramp",
])
def test_no_period_in_aperiodic_records(signal):
    q = np.arange(N)
    t = q / 6400.0
    x = {
        "chirp": np.sin(2 * np.pi * (10 * t + 200 * t**2)),
        "sine of 2.5 periods": np.sin(2 * np.pi * 2.5 * q / N),
        "sine of 0.3 periods": np.sin(2 * np.pi * 0.3 * q / N),
        "sine of period 1000.5": np.sin(2 * np.pi * q / 1000.5),
        "white noise": np.random.default_rng(0).normal(size=N),
        "ramp": q / N,
    }[signal]
    assert detect_period(x) == 0


def test_an_integer_sine_is_periodic():
    assert detect_period(np.sin(2 * np.pi * np.arange(N) / 512)) == 512


def test_bad_arguments():
    with pytest.raises(InputError, match="finite"):
        detect_period(np.full((100, 1), np.nan))
    with pytest.raises(InputError, match="min_period"):
        detect_period(np.zeros((100, 1)), min_period=1)
