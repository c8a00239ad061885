"""Input paths: excitation classes and path-based decimation.

The Bouc-Wen model is rate-independent: its output depends on the voltage
path, not on timing.  For fitting it, samples where the inputs barely move
carry no information beyond noise averaging, so experiments are decimated
along the path: a sample is kept every ``step_v`` of path length (L1 over
inputs), plus every turning point of every input (so the apexes of
triangles, where the hysteresis branches switch, are kept exactly).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray


@njit(cache=True, nogil=True)
def _keep_mask(U: NDArray[np.float64], step_v: float, turn_v: float) -> NDArray[np.bool_]:
    N, k = U.shape
    keep = np.zeros(N, dtype=np.bool_)
    keep[0] = True
    keep[N - 1] = True
    acc = 0.0
    # turning points with a hysteresis of turn_v: per input, the running
    # extreme since the last turn and its index
    ext = U[0].copy()
    ext_i = np.zeros(k, dtype=np.int64)
    direction = np.zeros(k, dtype=np.int64)  # +1 rising, -1 falling, 0 unknown
    for q in range(1, N):
        s = 0.0
        for j in range(k):
            s += abs(U[q, j] - U[q - 1, j])
        acc += s
        if acc >= step_v:
            keep[q] = True
            acc = 0.0
        for j in range(k):
            u = U[q, j]
            d = direction[j]
            if d == 0:
                if u - U[0, j] > turn_v or U[0, j] - u > turn_v:
                    direction[j] = 1 if u > U[0, j] else -1
                    ext[j] = u
                    ext_i[j] = q
            elif d == 1:
                if u > ext[j]:
                    ext[j] = u
                    ext_i[j] = q
                elif ext[j] - u > turn_v:
                    keep[ext_i[j]] = True
                    direction[j] = -1
                    ext[j] = u
                    ext_i[j] = q
            else:
                if u < ext[j]:
                    ext[j] = u
                    ext_i[j] = q
                elif u - ext[j] > turn_v:
                    keep[ext_i[j]] = True
                    direction[j] = 1
                    ext[j] = u
                    ext_i[j] = q
    return keep


def decimate_path(U: NDArray[np.float64], *, step_v: float = 0.5) -> NDArray[np.int64]:
    """Indices of the samples to keep of ``U`` (N, k) V: every ``step_v`` of path, plus turning points."""
    Ua = np.ascontiguousarray(U, dtype=np.float64)
    if step_v <= 0:
        return np.arange(Ua.shape[0])
    return np.flatnonzero(_keep_mask(Ua, float(step_v), float(step_v)))
