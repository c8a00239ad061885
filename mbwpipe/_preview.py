"""Preview inversion of the linear dynamics of an augmented model (beyond the paper: Sec. V at scan rates).

The augmented model's ``dynamics`` effect carries, per output, one or two bending modes (unit DC gain, the
exact discretisation of :func:`mbwpipe._filters.second_order`) and, per input, the amplifier's first-order lag
(:func:`mbwpipe._filters.first_order`).  The compensator inverts both around the hysteresis:

- the amplifier's lag ``c[q] = a c[q-1] + (1 - a) u[q]`` has the exact causal inverse
  ``u[q] = (c[q] - a c[q-1]) / (1 - a)``;
- a mode ``H(z) = N(z^-1) / Dn(z^-1)`` has the discretisation zero of a relative degree 2 system near
  z = -1 (-0.99 at 1 kHz sampled at 10 kHz): its causal inverse is stable but rings at the Nyquist
  frequency, and zeros outside the unit circle (two modes in parallel can have them) have no stable causal
  inverse at all.  The zeros are split: those inside the circle and away from -1 (``|z| < 1`` and not
  ``Re z < 0, |z| > 0.5``) are inverted causally; the others by zero-phase-error tracking (Tomizuka 1987):
  ``1 / B_u(z^-1)`` is replaced by ``B_u(z) / B_u(1)^2``, whose phase error is zero and whose gain error
  ``|B_u(e^jw)|^2 / B_u(1)^2 = 1 - kappa w^2 / 2 + O(w^4)`` is cancelled to second order by the symmetric
  FIR ``(1 + kappa) - kappa / 2 (z + z^-1)``.  The inverse is then non-causal by ``deg B_u + 1`` samples:
  the preview the compensator needs (2 samples for one mode).

The residual gain error is O(w^4): for one mode at 10 kHz, 2e-7 at 100 Hz and 4e-6 at 200 Hz.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
MAX_ORDER = 4  # two modes in parallel: numerator and denominator of order 4 (in z^-1)
NEGATIVE_ZERO_RADIUS = 0.5  # zeros with Re z < 0 beyond this radius are not inverted causally (Nyquist ringing)


def mode_polynomials(f0_hz: float, zeta: float, dt: float) -> tuple[FloatArray, FloatArray]:
    """Numerator and denominator in z^-1 of :func:`mbwpipe._filters.second_order` (unit DC gain).

    The filter is ``s[q] = Phi s[q-1] + Gamma x[q]``, ``y[q] = s_0[q]`` with ``s = [y, y']`` and
    ``Gamma = [1 - Phi_00, -Phi_10]`` (the input held at x[q] over the step to q).

    Parameters
    ----------
    f0_hz : float
        Natural frequency, Hz (> 0).
    zeta : float
        Damping ratio, 0 < zeta < 1.
    dt : float
        Sample interval, s.

    Returns
    -------
    (ndarray, ndarray)
        ``[b0, b1]`` and ``[1, a1, a2]``.
    """
    w = 2.0 * np.pi * f0_hz
    wd = w * np.sqrt(max(1.0 - zeta * zeta, 1e-12))
    e = np.exp(-zeta * w * dt)
    c, s = np.cos(wd * dt), np.sin(wd * dt)
    Phi = np.array([[e * (c + zeta * w / wd * s), e * s / wd], [-e * w * w / wd * s, e * (c - zeta * w / wd * s)]])
    Gam = np.array([1.0 - Phi[0, 0], -Phi[1, 0]])
    a1, a2 = -np.trace(Phi), np.linalg.det(Phi)
    h0, h1 = Gam[0], (Phi @ Gam)[0]
    return np.array([h0, h1 + a1 * h0]), np.array([1.0, a1, a2])


def _padd(p: FloatArray, q: FloatArray) -> FloatArray:
    out = np.zeros(max(p.size, q.size))
    out[:p.size] += p
    out[:q.size] += q
    return out


def axis_transfer(modes: list[tuple[float, float, float]], straight: float, dt: float) -> tuple[FloatArray, FloatArray]:
    """``straight + sum_i w_i H_i(z)`` as one rational function in z^-1 (numerator, denominator).

    Parameters
    ----------
    modes : list of (float, float, float)
        Per mode: frequency (Hz), damping ratio and weight (its share of the DC gain).
    straight : float
        The share that passes straight.
    dt : float
        Sample interval, s.

    Returns
    -------
    (ndarray, ndarray)
        Numerator and denominator coefficients in z^-1 (the denominator monic).
    """
    num = np.array([straight])
    den = np.array([1.0])
    for f0, zeta, w in modes:
        b, a = mode_polynomials(f0, zeta, dt)
        num = _padd(np.convolve(num, a), w * np.convolve(den, b))
        den = np.convolve(den, a)
    return num, den


@dataclass(frozen=True)
class AxisInverse:
    """The preview inverse of one output's dynamics: ``r_s = [num / den] (fir * r)``.

    Parameters
    ----------
    fir : ndarray, shape (L + 2,)
        Taps on r[p - 1], r[p], ..., r[p + L] (the non-causal part; ``[0, 1]`` when there is none).
    num, den : ndarray, shape (MAX_ORDER + 1,)
        The causal part in z^-1, ``den[0] = 1``.
    preview : int
        L, samples of the future the inverse reads.
    """

    fir: FloatArray
    num: FloatArray
    den: FloatArray
    preview: int

    @property
    def order(self) -> int:
        """Order of the causal part; -1 for the identity (no dynamics: r_s = r)."""
        nz = np.nonzero((self.num != 0) | (self.den != 0))[0]
        order = int(nz[-1]) if nz.size else 0
        identity = order == 0 and self.preview == 0 and self.num[0] == 1.0 and self.den[0] == 1.0
        return -1 if identity else order


IDENTITY = AxisInverse(np.array([0.0, 1.0]), np.eye(1, MAX_ORDER + 1)[0], np.eye(1, MAX_ORDER + 1)[0], 0)


def invert(num: FloatArray, den: FloatArray) -> AxisInverse:
    """The preview inverse of ``num / den`` (zero-phase-error tracking of the zeros it cannot invert causally).

    Parameters
    ----------
    num, den : ndarray
        The dynamics in z^-1, ``num[0] != 0`` (direct feed-through), orders up to :data:`MAX_ORDER`.

    Returns
    -------
    AxisInverse
    """
    num = np.trim_zeros(np.asarray(num, dtype=np.float64), "b")
    den = np.asarray(den, dtype=np.float64)
    zeros = np.roots(num) if num.size > 1 else np.zeros(0, dtype=complex)
    bad = (np.abs(zeros) >= 1.0) | ((zeros.real < 0) & (np.abs(zeros) > NEGATIVE_ZERO_RADIUS))
    good_poly = np.atleast_1d(np.real(np.poly(zeros[~bad]))) * num[0]  # B_s in z^-1, with the lead coefficient
    bu = np.atleast_1d(np.real(np.poly(zeros[bad])))  # B_u in z^-1, monic: beta_0 = 1
    du = bu.size - 1
    causal_num = np.zeros(MAX_ORDER + 1)
    causal_den = np.zeros(MAX_ORDER + 1)
    causal_num[:den.size] = den / good_poly[0]
    causal_den[:good_poly.size] = good_poly / good_poly[0]
    if du == 0:
        return AxisInverse(np.array([0.0, 1.0]), causal_num, causal_den, 0)
    g1 = float(np.sum(bu))
    lag = np.arange(du + 1)
    kappa = float(np.sum(np.outer(bu, bu) * (lag[:, None] - lag[None, :]) ** 2)) / g1 ** 2
    zpet = np.zeros(du + 3)  # taps on r[p - 1] .. r[p + du + 1]
    corr = np.array([-kappa / 2, 1.0 + kappa, -kappa / 2])  # on r[p - 1], r[p], r[p + 1]
    for i, beta in enumerate(bu):  # B_u(z) = sum beta_i z^i: beta_i on r[p + i]
        zpet[i:i + 3] += beta * corr / g1 ** 2
    return AxisInverse(zpet, causal_num, causal_den, du + 1)


def _axis_modes(fx: Any, a: int) -> tuple[list[tuple[float, float, float]], float]:
    """The modes (Hz, damping, weight) and the straight share of axis ``a`` of a ``dynamics`` effect."""
    # as Dynamics.apply: a second mode of 0 Hz is left out, a first of 0 Hz passes its share straight
    has2 = fx.mode2_hz is not None and fx.damping2 is not None and fx.weight2 is not None and fx.mode2_hz[a] > 0
    w2 = float(fx.weight2[a]) if has2 else 0.0
    w1 = float(fx.weight[a]) if fx.weight is not None else 1.0 - w2
    second = (float(fx.mode2_hz[a]), float(fx.damping2[a]), w2) if has2 else (0.0, 0.0, 0.0)
    modes = []
    straight = 1.0 - w1 - w2
    for f, z, w in ((float(fx.mode_hz[a]), float(fx.damping[a]), w1), second):
        if f > 0 and w != 0:
            modes.append((f, z, w))
        else:
            straight += w
    return modes, straight


def dynamics_transfers(fx: Any, n_outputs: int, dt: float) -> list[tuple[FloatArray, FloatArray] | None]:
    """Per output, the modes of a built ``dynamics`` effect as one rational function in z^-1 (None: no mode).

    Parameters
    ----------
    fx : mbwpipe.effects.Dynamics or None
        The effect; None: no dynamics.
    n_outputs : int
        Number of outputs.
    dt : float
        Sample interval, s.

    Returns
    -------
    list of (ndarray, ndarray) or None
        Numerator and denominator per output.
    """
    out: list[tuple[FloatArray, FloatArray] | None] = [None] * n_outputs
    if fx is None:
        return out
    for a, i in enumerate(fx.axes):
        modes, straight = _axis_modes(fx, a)
        if modes:
            out[i] = axis_transfer(modes, straight, dt)
    return out


def dynamics_inverses(fx: Any, n_outputs: int, dt: float) -> list[AxisInverse]:
    """Per output, the preview inverse of a built ``dynamics`` effect (identity where it does not act).

    Parameters
    ----------
    fx : mbwpipe.effects.Dynamics or None
        The effect (modes of 0 Hz pass their share straight); None: no dynamics.
    n_outputs : int
        Number of outputs.
    dt : float
        Sample interval, s.

    Returns
    -------
    list of AxisInverse
    """
    return [IDENTITY if tf is None else invert(*tf) for tf in dynamics_transfers(fx, n_outputs, dt)]


def amplifier_decays(fx: Any, n_inputs: int, dt: float) -> FloatArray:
    """Per input, the decay ``a = exp(-dt / tau)`` of its amplifier's first-order lag (0: none).

    Parameters
    ----------
    fx : mbwpipe.effects.Dynamics or None
        The effect (``amplifier_hz`` on its ``inputs``).
    n_inputs : int
        Number of inputs.
    dt : float
        Sample interval, s.

    Returns
    -------
    ndarray, shape (k,)
    """
    out = np.zeros(n_inputs)
    if fx is None or fx.amplifier_hz <= 0:
        return out
    tau = 1.0 / (2 * np.pi * fx.amplifier_hz)
    for j in fx.inputs:
        out[j] = np.exp(-dt / tau)
    return out
