"""Small array helpers shared by the formats and the stages (numpy only)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def column_ranges(A: ArrayLike) -> NDArray[np.float64]:
    """Peak-to-peak of each column of ``A`` (N, c).

    Column by column: numpy's axis-0 reductions of a C-ordered (N, 3) array
    run about ten times slower than three 1-D ones.

    Parameters
    ----------
    A : array_like, shape (N, c) or (N,)
        Samples, time on axis 0; a 1-D array is one column.

    Returns
    -------
    ndarray, shape (c,)
        ``max - min`` of each column, in the unit of ``A``.
    """
    arr = np.asarray(A, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[:, None]
    return np.array([float(np.ptp(arr[:, j])) for j in range(arr.shape[1])])


def mean_rate_hz(t: ArrayLike) -> float:
    """Mean sample rate of the times ``t``, Hz: (N - 1) over the span (1 Hz for a single sample).

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times, s.

    Returns
    -------
    float
    """
    arr = np.asarray(t, dtype=np.float64)
    if arr.size < 2:
        return 1.0
    return (arr.size - 1) / max(float(arr[-1] - arr[0]), 1e-12)
