"""Stable inversion with preview of MIMO discrete-time linear dynamics (beyond the paper: Sec. V with dynamics).

Given ``G(z) = C (zI - A)^-1 B + D`` (n outputs, p inputs, m states, stable ``A``) and a reference ``r[q]``
(N, n), the inputs ``w[q]`` (N, p) that make ``G w`` follow ``r`` are the minimiser of the tracking cost
over the whole reference, the system starting at rest (``x[0] = 0``)::

    J = sum_q |C x[q] + D w[q] - r[q]|^2 + lam |w[q]|^2,      x[q+1] = A x[q] + B w[q]

with a small regularisation ``lam`` (``ridge`` times the squared largest singular value of the DC gain
``G(1)``).  This is the exact time-domain stable inversion, solved by the linear-quadratic tracker: the
stabilising solution ``P`` of the discrete algebraic Riccati equation gives the feedback ``K`` and
``Phi = (A - B K)^T``, which is stable; the reference enters through the costate ``v``, run *backwards*
in time from the end of the reference, ``v[q] = Phi v[q+1] + (C - D K)^T r[q]``; the inputs then follow
forwards, ``w[q] = -K x[q] + M^-1 (D^T r[q] + B^T v[q+1])`` with ``M = D^T D + lam I + B^T P B``.

Why this method (and not the split of the inverse system into stable and anti-stable parts of
Silverman / Devasia-Chen-Paden, which it generalises):

- it needs no inverse system: a singular ``D`` (the relative degree of sampled modes, ``D = 0`` for a
  strictly proper plant, different relative degrees per channel) needs no structure algorithm and no
  delay chosen by hand; the preview of the relative degree comes out of the costate;
- zeros outside the unit circle (non-minimum phase: non-collocated sensors) and near -1 (the
  discretisation zeros of sampled modes) are handled alike: as ``lam -> 0`` the tracker's closed-loop poles
  go to the plant's stable zeros and to the mirror images ``1 / z0`` of the unstable ones, so the backward
  costate carries the anti-causal part of the inverse, a zero at -1 is not excited at the Nyquist
  frequency (its ringing would cost ``lam |w|^2``), and every recursion is stable;
- non-square systems get a stated rule for free: least squares on the outputs for ``n > p``, the smallest
  inputs among those that track for ``n < p`` (the dynamic analogue of the Moore-Penrose inverse D^+).

For an offline reference the preview is the whole reference: exact up to the regularisation and the two
edges (the start, where an anti-causal inverse would have had to act before the first sample, and the
end, where the reference is taken as 0 afterwards).  With ``preview = L`` the costate sums the reference
over ``L + 1`` samples only (``v[q] = sum_{i<=L} Phi^i (C - D K)^T r[q+i]``, one recursion): the error
falls as ``rho(Phi)^L``; :func:`preview_needed` gives the ``L`` at which it is below a tolerance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import linalg

from .errors import InputError

FloatArray = NDArray[np.float64]
#: The default regularisation, relative to the squared largest singular value of the DC gain.
RIDGE = 1e-10


@dataclass(frozen=True, eq=False)
class Tracker:
    """The linear-quadratic tracker that inverts ``G`` (module docstring): gains of the two recursions.

    Parameters
    ----------
    A, B, C, D : ndarray
        The dynamics (m x m, m x p, n x m, n x p).
    K : ndarray, shape (p, m)
        The state feedback.
    M_inv : ndarray, shape (p, p)
        ``(D^T D + lam I + B^T P B)^-1``.
    lam : float
        The regularisation, in the units of ``|w|^2`` per ``|r|^2``.
    """

    A: FloatArray
    B: FloatArray
    C: FloatArray
    D: FloatArray
    K: FloatArray
    M_inv: FloatArray
    lam: float

    @property
    def costate_radius(self) -> float:
        """Spectral radius of ``Phi = (A - B K)^T``: the backward costate decays by it per sample (< 1)."""
        return float(np.max(np.abs(np.linalg.eigvals(self.A - self.B @ self.K)), initial=0.0))


def dc_gain(A: ArrayLike, B: ArrayLike, C: ArrayLike, D: ArrayLike) -> FloatArray:
    """``G(1) = C (I - A)^-1 B + D``, the gain at zero frequency.

    Parameters
    ----------
    A, B, C, D : array_like
        The dynamics (m x m, m x p, n x m, n x p); ``A`` stable.

    Returns
    -------
    ndarray, shape (n, p)
    """
    A, B, C, D = (np.asarray(M, dtype=np.float64) for M in (A, B, C, D))
    if A.shape[0] == 0:
        return D.copy()
    return np.asarray(C @ np.linalg.solve(np.eye(A.shape[0]) - A, B) + D, dtype=np.float64)


def tracker(A: ArrayLike, B: ArrayLike, C: ArrayLike, D: ArrayLike, *, ridge: float = RIDGE) -> Tracker:
    """The tracker of ``G(z) = C (zI - A)^-1 B + D`` (module docstring).

    Parameters
    ----------
    A, B, C, D : array_like
        The dynamics (m x m, m x p, n x m, n x p), ``A`` stable.
    ridge : float
        The regularisation relative to ``sigma_max(G(1))^2`` (> 0).

    Returns
    -------
    Tracker

    Raises
    ------
    InputError
        A zero DC gain, a non-positive ridge, or a Riccati equation without a stabilising solution.
    """
    A, B, C, D = (np.asarray(M, dtype=np.float64) for M in (A, B, C, D))
    if not ridge > 0:
        raise InputError(f"the regularisation must be > 0, got {ridge}")
    p = B.shape[1]
    s = np.linalg.svd(dc_gain(A, B, C, D), compute_uv=False)
    if not s.size or not s[0] > 0:
        raise InputError("the dynamics have zero gain at zero frequency: nothing to invert")
    lam = float(ridge * s[0] ** 2)
    R = D.T @ D + lam * np.eye(p)
    Q = C.T @ C
    S = C.T @ D
    try:
        P = linalg.solve_discrete_are(A, B, Q, R, s=S, balanced=True)
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise InputError(f"the dynamics cannot be inverted stably (Riccati equation: {exc})") from None
    P = 0.5 * (P + P.T)
    M = R + B.T @ P @ B
    M_inv = np.linalg.inv(M)
    K = M_inv @ (S.T + B.T @ P @ A)
    out = Tracker(A=A, B=B, C=C, D=D, K=K, M_inv=M_inv, lam=lam)
    if not out.costate_radius < 1.0:
        raise InputError("the dynamics cannot be inverted stably (the tracker's closed loop is not stable)")
    return out


def preview_needed(track: Tracker, *, tol: float = 1e-9) -> int:
    """The preview (samples) beyond which the costate's kernel is below ``tol`` of its first tap.

    Parameters
    ----------
    track : Tracker
        The tracker.
    tol : float
        Relative size of the neglected tail.

    Returns
    -------
    int
        ``ceil(log tol / log rho(Phi))`` (0 for a tracker whose costate does not carry on).
    """
    rho = track.costate_radius
    return 0 if rho <= 0.0 else int(math.ceil(math.log(tol) / math.log(rho)))


def stable_inverse(track: Tracker, R: ArrayLike, *, preview: int | None = None) -> FloatArray:
    """The inputs ``W`` (N, p) that make ``G`` (from rest) follow ``R`` (N, n): the tracker's optimum.

    Parameters
    ----------
    track : Tracker
        The tracker of ``G`` (:func:`tracker`).
    R : array_like, shape (N, n)
        The reference, in the units of G's outputs, one row per sample.
    preview : int, optional
        Samples of the future the costate sums (``L``; ``w[q]`` then reads ``r[q .. q + L + 1]``); None:
        the whole reference (the exact offline inverse).

    Returns
    -------
    ndarray, shape (N, p)

    Raises
    ------
    InputError
        A reference of the wrong shape, non-finite, or a negative preview.
    """
    Ra = np.ascontiguousarray(R, dtype=np.float64)
    n, m = track.C.shape
    if Ra.ndim != 2 or Ra.shape[1] != n or not np.all(np.isfinite(Ra)):
        raise InputError(f"the reference must be (N, {n}) finite values")
    if preview is not None and preview < 0:
        raise InputError(f"the preview must be >= 0 samples, got {preview}")
    N = Ra.shape[0]
    CK = track.C - track.D @ track.K
    Phi = (track.A - track.B @ track.K).T
    c = Ra @ CK  # (N, m): (C - D K)^T r[q] per row
    v = np.zeros((N + 1, m))  # v[q], v[N] = 0
    if preview is None:
        for q in range(N - 1, -1, -1):
            v[q] = Phi @ v[q + 1] + c[q]
    else:
        tail = np.linalg.matrix_power(Phi, preview + 1)
        for q in range(N - 1, -1, -1):
            v[q] = Phi @ v[q + 1] + c[q]
            if q + preview + 1 < N:
                v[q] -= tail @ c[q + preview + 1]
    g = (Ra @ track.D + v[1:] @ track.B) @ track.M_inv.T  # M^-1 (D^T r[q] + B^T v[q+1]) per row
    W = np.empty((N, track.B.shape[1]))
    x = np.zeros(m)
    Acl = track.A - track.B @ track.K
    for q in range(N):
        W[q] = g[q] - track.K @ x
        x = Acl @ x + track.B @ g[q]
    return W
