"""Compiled linear filters and operators used by the rig's effects (time on axis 0)."""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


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
    for q in range(x.shape[0]):
        dt = t[q] - prev_t
        a = np.exp(-dt / tau) if tau > 0 else 0.0
        acc = a * acc + (1.0 - a) * x[q]
        y[q] = acc
        prev_t = t[q]
    return y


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
