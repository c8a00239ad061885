"""Compiled linear filters and operators used by the rig's effects (time on axis 0)."""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
DT_RTOL = 1e-9  # intervals within this relative difference share their decay factor


@njit(cache=True, nogil=True)
def first_order(x: FloatArray, t: FloatArray, tau: float) -> FloatArray:
    """Low-pass ``tau y' + y = x`` on samples at times ``t``, exact for x held over each interval; y(0) = 0.

    Parameters
    ----------
    x : ndarray, shape (N,)
        Input samples (float64, any unit).
    t : ndarray, shape (N,)
        Sample times, s (increasing; need not be uniform).
    tau : float
        Time constant, s; ``tau <= 0`` passes ``x`` through.

    Returns
    -------
    ndarray, shape (N,)
        The filtered signal, in the unit of ``x``.
    """
    y = np.empty_like(x)
    acc = 0.0
    prev_t = t[0]
    last_dt = 0.0
    a = 1.0 if tau > 0 else 0.0  # the factor of an interval of last_dt (recomputed only when it changes by more than DT_RTOL)
    for q in range(x.shape[0]):
        dt = t[q] - prev_t
        if abs(dt - last_dt) > DT_RTOL * last_dt:  # sample times of a uniform grid differ in their last bits
            a = np.exp(-dt / tau) if tau > 0 else 0.0
            last_dt = dt
        acc = a * acc + (1.0 - a) * x[q]
        y[q] = acc
        prev_t = t[q]
    return y


@njit(cache=True, nogil=True)
def add_first_order_bank(x: FloatArray, t: FloatArray, taus: FloatArray, weights: FloatArray,
                         out: FloatArray) -> None:
    """Add ``sum_l weights[l] * first_order(x, t, taus[l])`` to ``out``, term by term in the order of the bank.

    The same numbers as adding each :func:`first_order` output in turn (the same operations, in the same order),
    in one pass over the samples: the bank's recursions run side by side.

    Parameters
    ----------
    x : ndarray, shape (N,)
        Input samples (any unit).
    t : ndarray, shape (N,)
        Sample times, s (increasing).
    taus : ndarray, shape (L,)
        Time constants, s (``<= 0``: that element passes ``x``).
    weights : ndarray, shape (L,)
        The weight of each element.
    out : ndarray, shape (N,)
        Added to in place (may be a strided view), in the unit of ``x``.
    """
    L = taus.shape[0]
    acc = np.zeros(L)
    a = np.empty(L)
    for ell in range(L):
        a[ell] = 1.0 if taus[ell] > 0 else 0.0
    prev_t = t[0]
    last_dt = 0.0
    for q in range(x.shape[0]):
        dt = t[q] - prev_t
        if abs(dt - last_dt) > DT_RTOL * last_dt:
            for ell in range(L):
                a[ell] = np.exp(-dt / taus[ell]) if taus[ell] > 0 else 0.0
            last_dt = dt
        o = out[q]
        xq = x[q]
        for ell in range(L):
            acc[ell] = a[ell] * acc[ell] + (1.0 - a[ell]) * xq
            o = o + weights[ell] * acc[ell]
        out[q] = o
        prev_t = t[q]


@njit(cache=True, nogil=True)
def second_order(x: FloatArray, dt: float, f0_hz: float, zeta: float) -> FloatArray:
    """A unit-DC-gain mode ``y'' + 2 zeta w y' + w^2 y = w^2 x`` (w = 2 pi f0), exact for x held per sample.

    Starts at rest at y = x[0].

    Parameters
    ----------
    x : ndarray, shape (N,)
        Input samples (float64, any unit), uniformly sampled.
    dt : float
        Sample interval, s.
    f0_hz : float
        Natural frequency of the mode, Hz.
    zeta : float
        Damping ratio; the closed form assumes an underdamped mode, 0 < zeta < 1.

    Returns
    -------
    ndarray, shape (N,)
        The mode's response, in the unit of ``x``.
    """
    w = 2.0 * np.pi * f0_hz
    # state-transition of [y, y'] over dt for the homogeneous part, closed form (underdamped)
    wd = w * np.sqrt(max(1.0 - zeta * zeta, 1e-12))
    e = np.exp(-zeta * w * dt)
    c, s = np.cos(wd * dt), np.sin(wd * dt)
    p11 = e * (c + zeta * w / wd * s)
    p12 = e * s / wd
    p21 = -e * w * w / wd * s
    p22 = e * (c - zeta * w / wd * s)
    y = np.empty_like(x)
    pos = x[0]
    vel = 0.0
    for q in range(x.shape[0]):
        # the input held at x[q] over the step: the equilibrium is x[q]
        d = pos - x[q]
        pos_new = x[q] + p11 * d + p12 * vel
        vel = p21 * d + p22 * vel
        pos = pos_new
        y[q] = pos
    return y


@njit(cache=True, nogil=True)
def play(x: FloatArray, half_width: float) -> FloatArray:
    """The play (backlash) operator of half width ``half_width``, starting centred on x[0].

    Parameters
    ----------
    x : ndarray, shape (N,)
        Input samples (float64, any unit).
    half_width : float
        Half width of the play, in the unit of ``x``.

    Returns
    -------
    ndarray, shape (N,)
        The operator's output: it follows ``x`` only once ``x`` moves more than
        ``half_width`` away from it.
    """
    y = np.empty_like(x)
    p = x[0]
    for q in range(x.shape[0]):
        if x[q] - p > half_width:
            p = x[q] - half_width
        elif p - x[q] > half_width:
            p = x[q] + half_width
        y[q] = p
    return y


@njit(cache=True, nogil=True)
def mode_moments(x: FloatArray, r: FloatArray, dt: float, modes: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Centred normal equations of ``r`` on the columns ``second_order(x, mode) - x``, in one pass.

    The columns are what each mode of ``modes`` adds to the signal ``x`` (the recurrence of
    :func:`second_order`, computed on the fly: no column is stored), their means and that of ``r``
    removed; used to profile mode frequencies fast.

    Parameters
    ----------
    x : ndarray, shape (N,)
        The signal the modes act on, uniformly sampled.
    r : ndarray, shape (N,)
        The residual regressed on the columns, in the unit of ``x``.
    dt : float
        Sample interval, s.
    modes : ndarray, shape (m, 2)
        Per mode, f0 in Hz and the damping ratio (underdamped).

    Returns
    -------
    (ndarray, ndarray)
        X^T X (m, m) and X^T r (m,) of the centred columns.
    """
    m = modes.shape[0]
    n = x.shape[0]
    P = np.empty((m, 4))
    for a in range(m):
        w = 2.0 * np.pi * modes[a, 0]
        zeta = modes[a, 1]
        wd = w * np.sqrt(max(1.0 - zeta * zeta, 1e-12))
        e = np.exp(-zeta * w * dt)
        c, s = np.cos(wd * dt), np.sin(wd * dt)
        P[a, 0] = e * (c + zeta * w / wd * s)
        P[a, 1] = e * s / wd
        P[a, 2] = -e * w * w / wd * s
        P[a, 3] = e * (c - zeta * w / wd * s)
    pos = np.full(m, x[0])
    vel = np.zeros(m)
    col = np.empty(m)
    sx = np.zeros(m)
    sxx = np.zeros((m, m))
    sxr = np.zeros(m)
    sr = 0.0
    for q in range(n):
        for a in range(m):
            d = pos[a] - x[q]
            p_new = x[q] + P[a, 0] * d + P[a, 1] * vel[a]
            vel[a] = P[a, 2] * d + P[a, 3] * vel[a]
            pos[a] = p_new
            col[a] = p_new - x[q]
        sr += r[q]
        for a in range(m):
            sx[a] += col[a]
            sxr[a] += col[a] * r[q]
            for b in range(m):
                sxx[a, b] += col[a] * col[b]
    G = np.empty((m, m))
    g = np.empty(m)
    for a in range(m):
        g[a] = sxr[a] - sx[a] * sr / n
        for b in range(m):
            G[a, b] = sxx[a, b] - sx[a] * sx[b] / n
    return G, g
