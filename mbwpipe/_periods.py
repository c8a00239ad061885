"""The period of a periodic input, found in the samples.

A record of ``N`` samples is taken to be ``N / P`` periods of ``P`` samples when
every period repeats the others within the noise: for each channel, the RMS of
the difference between successive periods, and between each period and the
first, is at most ``rel_tol`` of the channel's RMS about its mean.  Comparing
with the first period as well as the previous one keeps a slow drift or a slow
sine (whose successive short blocks differ little, but whose first and last
differ much) from passing for a periodic signal.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from .errors import InputError

MIN_PERIOD_SAMPLES = 16
PERIOD_REL_TOL = 0.01  # measured multisine inputs differ between periods by up to ~0.2 % of their RMS


def period_candidates(n_samples: int, *, min_period: int = MIN_PERIOD_SAMPLES) -> list[int]:
    """The periods a record of ``n_samples`` can hold: divisors P >= ``min_period`` with N / P >= 2, smallest first.

    Parameters
    ----------
    n_samples : int
        Samples of the record, N.
    min_period : int
        Smallest period, samples.

    Returns
    -------
    list of int
        The candidate periods, samples, ascending.
    """
    N = int(n_samples)
    small = [d for d in range(1, int(np.sqrt(N)) + 1) if N % d == 0]
    divisors = sorted(set(small) | {N // d for d in small})
    return [P for P in divisors if P >= min_period and N // P >= 2]


def _repeats(X: np.ndarray, P: int, scale: np.ndarray, rel_tol: float) -> bool:
    """Whether X (N, k) is N / P periods of P samples within ``rel_tol`` of ``scale`` (k,) per channel."""
    periods = X.reshape(-1, P, X.shape[1])
    limit = (rel_tol * scale) ** 2
    first_two = np.mean((periods[1] - periods[0]) ** 2, axis=0)  # cheap rejection first
    if np.any(first_two > limit):
        return False
    successive = np.mean((periods[1:] - periods[:-1]) ** 2, axis=1)  # (m - 1, k)
    from_first = np.mean((periods[1:] - periods[:1]) ** 2, axis=1)
    return bool(np.all(successive <= limit) and np.all(from_first <= limit))


def detect_period(U: ArrayLike, *, min_period: int = MIN_PERIOD_SAMPLES, rel_tol: float = PERIOD_REL_TOL) -> int:
    """The smallest period, in samples, that the inputs repeat with; 0 if none.

    Channels that are constant (a peak-to-peak below 1e-12 of their largest
    magnitude) are left out: they repeat with any period.  With no channel
    left, the record is not periodic.

    Parameters
    ----------
    U : array_like, shape (N, k)
        The inputs (any unit), time on axis 0.
    min_period : int
        Smallest period considered, samples (at least 2).
    rel_tol : float
        Largest RMS difference between periods, fraction of each channel's RMS about its mean.

    Returns
    -------
    int
        P with N % P == 0, P >= ``min_period`` and N / P >= 2, the smallest that passes; 0 when none does.

    Raises
    ------
    InputError
        U not 1-D or 2-D or not finite, ``min_period`` < 2 or ``rel_tol`` not in (0, 1).
    """
    X = np.asarray(U, dtype=np.float64)
    X = X[:, None] if X.ndim == 1 else X
    if X.ndim != 2 or not np.all(np.isfinite(X)):
        raise InputError(f"detect_period takes finite inputs of shape (N, k), got shape {X.shape}")
    if min_period < 2 or not 0 < rel_tol < 1:
        raise InputError(f"detect_period: min_period >= 2 and 0 < rel_tol < 1, got {min_period}, {rel_tol}")
    moving = np.ptp(X, axis=0) > 1e-12 * np.max(np.abs(X), axis=0, initial=0.0)
    if not moving.any():
        return 0
    X = X[:, moving] - X[:, moving].mean(axis=0)
    scale = np.sqrt(np.mean(X**2, axis=0))
    for P in period_candidates(X.shape[0], min_period=min_period):
        if _repeats(X, P, scale, rel_tol):
            return P
    return 0
