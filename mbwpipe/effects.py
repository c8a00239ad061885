"""Unmodelled effects of a real piezotube, as separate parts of the simulated rig.

The classical Bouc-Wen model (Eq. 4) is rate-independent and odd-symmetric;
a real tube is neither.  Each effect here is one ``[[effects]]`` table of a
rig file, acts on the outputs named in ``axes`` (default: all), can be
switched off with ``enabled = false``, and draws any randomness from the
generator the rig passes.  Magnitudes take one number or one per axis.
Defaults and their sources:

``creep``
    A linear creep operator (Croft and Devasia): first-order elements with
    time constants one decade apart, driven by the linear part (D U)_i of
    output i; each adds ``gain_per_decade`` of its driver once settled, so
    a step response grows by about that fraction per decade of time between
    the first and the last time constant (PI: ΔL(t) = ΔL(0.1 s)[1 + γ
    log10(t / 0.1 s)], γ = 0.01-0.02).  Default γ = 0.015, τ = 0.1, 1, 10,
    100 s.
``dynamics``
    Structural dynamics and rate dependence: a lightly damped bending mode
    per axis (unit DC gain; default 1.0 kHz, ζ = 0.02: a PT230.94-class tube
    with a tip mass of ~1 g, beam estimate 0.5-1.2 kHz) applied to the core
    output, and the high-voltage amplifier's bandwidth (first-order, default
    3 kHz) applied to the voltages of the inputs it drives.
``asymmetry``
    An even part: y_i += c s_i ((D U)_i / s_i)^2 with s_i = ``sum_j |D_ij|``
    200 V, so that positive and negative voltages give different strokes;
    default c = 0.04 (2 % of range at ±200 V; the paper notes non-symmetric
    coupling loops, Fig. 7 f, h).
``drift``
    Thermal drift, input independent: a ramp of ``rate_um_per_s`` (sign drawn
    from the generator unless ``signed = true``), an exponential settling of
    ``settle_um`` with ``settle_s``, and a random walk of
    ``walk_um_per_sqrt_s``.  Default 3 nm/s, 50 nm over 30 s, 1 nm/√s (an
    estimate for a scanner warming up; tens of nm per minute).
``play``
    Mechanical play (backlash) of half width ``half_width_um`` on the
    output: not a piezo effect, kept as an *open-set* effect outside the
    diagnosis library (blind tests must call it unexplained).
``sensor``
    A nonlinear displacement sensor, y + c s_i (y/s_i)^3 (default c = 0.02):
    the second open-set effect.

Forms beyond the defaults, so that a rig need not mirror the diagnosis'
candidates: creep driven by the output (a creep operator after the
hysteresis) or following the logarithmic law; a second bending mode; an
even part of the output, or a cubic even part ``|x|^3``; a slow polynomial
drift.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from . import _filters
from .errors import FormatError, InputError
from .formats.rig import RigConfig, check_keys, per_channel
from .model import BoucWenParams, simulate

FloatArray = NDArray[np.float64]
REFERENCE_V = 200.0  # V: the voltage at which the asymmetry's even part is c s_i (s_i = sum_j |D_ij| 200 V)


class Effect(Protocol):
    """An unmodelled effect, acting on the voltages before the core and on the displacements after it.

    ``apply_input(t, U, rng)`` takes times (N,) s and applied voltages (N, k)
    V and returns the voltages the core sees (most effects: ``U`` itself);
    ``apply(t, U, Y, rng)`` takes the core's voltages and displacements (N, n)
    µm and returns new displacements (N, n) µm.

    Attributes
    ----------
    name : str
        The effect's ``type`` in a rig file (a key of :data:`EFFECTS`).
    """

    name: str

    def apply_input(self, t: FloatArray, U: FloatArray, rng: np.random.Generator) -> FloatArray:
        """The voltages the core sees.

        Parameters
        ----------
        t : ndarray, shape (N,)
            Sample times, s.
        U : ndarray, shape (N, k)
            Applied voltages, V.
        rng : numpy.random.Generator
            Source of any randomness.

        Returns
        -------
        ndarray, shape (N, k)
            Voltages at the core, V (``U`` itself if the effect does not act on them).
        """
        ...

    def apply(self, t: FloatArray, U: FloatArray, Y: FloatArray, rng: np.random.Generator) -> FloatArray:
        """The displacements with the effect.

        Parameters
        ----------
        t : ndarray, shape (N,)
            Sample times, s.
        U : ndarray, shape (N, k)
            Voltages at the core, V.
        Y : ndarray, shape (N, n)
            Displacements before the effect, µm (not modified).
        rng : numpy.random.Generator
            Source of any randomness.

        Returns
        -------
        ndarray, shape (N, n)
            Displacements after the effect, µm.
        """
        ...


EffectFactory = Callable[[Mapping[str, Any], RigConfig], Effect]


class _OnOutput:
    """For effects that act on the displacements only: the voltages pass unchanged."""

    def apply_input(self, t: FloatArray, U: FloatArray, rng: np.random.Generator) -> FloatArray:
        return U


def _axes(table: Mapping[str, Any], config: RigConfig) -> tuple[int, ...]:
    names = table.get("axes", list(config.outputs))
    if isinstance(names, str):
        names = [names]
    bad = [a for a in names if a not in config.outputs]
    if bad:
        raise InputError(f"effect {table['type']}: unknown axes {bad} (outputs: {list(config.outputs)})")
    return tuple(config.outputs.index(a) for a in names)


def _per_axis(table: Mapping[str, Any], key: str, default: float, count: int) -> FloatArray:
    return per_channel(table.get(key, default), count, f"effect {table['type']}: {key} (one per axis)")


def _check_keys(table: Mapping[str, Any], allowed: set[str]) -> None:
    """A key the effect does not know is an error of the file's format, as a misspelt key elsewhere in a rig file."""
    try:
        check_keys(table, sorted(allowed | {"type", "axes", "enabled"}))
    except InputError as exc:
        raise FormatError(f"effect {table['type']}: {exc}") from None


def _uniform_dt(t: FloatArray) -> float:
    dt = np.diff(t)
    return float(np.median(dt)) if dt.size else 1.0


@dataclass(frozen=True)
class Creep(_OnOutput):
    """Effect ``creep``: first-order elements driven by the linear part (D U)_i (Croft and Devasia).

    Parameters
    ----------
    axes : tuple of int
        Indices of the outputs it acts on.
    gain_per_decade : ndarray, shape (len(axes),)
        Fraction of the driver each element adds once settled.
    time_constants_s : tuple of float
        Time constants of the elements, s.
    D : ndarray, shape (n, k)
        The rig's piezoelectric gains, µm/V (the driver is (D U)_i).
    driver : {"input", "output"}
        ``input``: the elements are driven by (D U)_i, creep on the input path (as Kuhnen's creep operator on
        the voltage); ``output``: by the displacement y_i itself, a creep operator in cascade after the
        hysteresis.
    weights : ndarray, shape (len(axes), len(time_constants_s)), optional
        A weight per axis and element (free weights over a bank, as diagnose fits them); when given,
        ``gain_per_decade`` is not used.
    """

    name = "creep"
    axes: tuple[int, ...]
    gain_per_decade: FloatArray  # (len(axes),), fraction of the driver per element
    time_constants_s: tuple[float, ...]
    D: FloatArray
    driver: str = "input"
    weights: FloatArray | None = None  # (len(axes), len(time_constants_s)), per-element weights

    def apply(self, t: FloatArray, U: FloatArray, Y: FloatArray, rng: np.random.Generator) -> FloatArray:
        """Add to output i, per time constant tau, ``gain_per_decade`` times (D U)_i low-passed with tau.

        Parameters
        ----------
        t : ndarray, shape (N,)
            Sample times, s.
        U : ndarray, shape (N, k)
            Voltages at the core, V.
        Y : ndarray, shape (N, n)
            Displacements before the effect, µm (not modified).
        rng : numpy.random.Generator
            Not used (the effect is deterministic).

        Returns
        -------
        ndarray, shape (N, n)
            Displacements after the effect, µm.
        """
        out = Y.copy()
        drive = U @ self.D.T if self.driver == "input" else Y
        taus = np.asarray(self.time_constants_s, dtype=np.float64)
        for a, i in enumerate(self.axes):
            v = np.ascontiguousarray(drive[:, i])
            w = np.full(taus.size, self.gain_per_decade[a]) if self.weights is None else self.weights[a]
            _filters.add_first_order_bank(v, t, taus, np.ascontiguousarray(w, dtype=np.float64), out[:, i])
        return out


@dataclass(frozen=True)
class Dynamics:
    """Effect ``dynamics``: a bending mode per output and the amplifiers' bandwidth.

    Parameters
    ----------
    axes : tuple of int
        Indices of the outputs it acts on.
    mode_hz : ndarray, shape (len(axes),)
        Frequency of each output's mode, Hz (0: none).
    damping : ndarray, shape (len(axes),)
        Damping ratio of each mode.
    amplifier_hz : float
        First-order bandwidth of the amplifiers, Hz (<= 0: none).
    inputs : tuple of int
        Indices of the inputs whose amplifier is band-limited.
    mode2_hz, damping2 : ndarray, shape (len(axes),), optional
        A second mode in parallel, Hz (0: none), and its damping ratio.
    weight2 : ndarray, shape (len(axes),), optional
        The share of the DC gain the second mode carries (the first keeps 1 - weight2).
    weight : ndarray, shape (len(axes),), optional
        The share of the DC gain the first mode carries; when given, the rest, 1 - weight - weight2, passes
        straight (a mode with a zero pair: a mode that moves part of the output only).
    """

    name = "dynamics"
    axes: tuple[int, ...]
    mode_hz: FloatArray
    damping: FloatArray
    amplifier_hz: float
    inputs: tuple[int, ...]  # inputs whose amplifier is band-limited
    mode2_hz: FloatArray | None = None  # (len(axes),), a second mode in parallel (0: none)
    damping2: FloatArray | None = None
    weight2: FloatArray | None = None  # share of the DC gain carried by the second mode
    weight: FloatArray | None = None  # share carried by the first mode (default 1 - weight2, nothing straight)

    def apply_input(self, t: FloatArray, U: FloatArray, rng: np.random.Generator) -> FloatArray:
        """The voltages low-passed by the amplifiers of :attr:`inputs` (first order, ``amplifier_hz``).

        Parameters
        ----------
        t : ndarray, shape (N,)
            Sample times, s.
        U : ndarray, shape (N, k)
            Applied voltages, V.
        rng : numpy.random.Generator
            Not used (the effect is deterministic).

        Returns
        -------
        ndarray, shape (N, k)
            Voltages at the core, V.
        """
        if self.amplifier_hz <= 0:
            return U
        out = U.copy()
        tau = 1.0 / (2 * np.pi * self.amplifier_hz)
        for j in self.inputs:
            out[:, j] = _filters.first_order(np.ascontiguousarray(U[:, j]), t, tau)
        return out

    def apply(self, t: FloatArray, U: FloatArray, Y: FloatArray, rng: np.random.Generator) -> FloatArray:
        """Each output of :attr:`axes` through its unit-DC-gain mode (sample interval: median of ``diff(t)``).

        Parameters
        ----------
        t : ndarray, shape (N,)
            Sample times, s.
        U : ndarray, shape (N, k)
            Voltages at the core, V.
        Y : ndarray, shape (N, n)
            Displacements before the effect, µm (not modified).
        rng : numpy.random.Generator
            Not used (the effect is deterministic).

        Returns
        -------
        ndarray, shape (N, n)
            Displacements after the effect, µm.
        """
        out = Y.copy()
        dt = _uniform_dt(t)
        if self.weight is not None:
            return self._weighted(out, Y, dt)
        for a, i in enumerate(self.axes):
            if self.mode_hz[a] > 0:
                out[:, i] = _filters.second_order(np.ascontiguousarray(Y[:, i]), dt, self.mode_hz[a], self.damping[a])
            if self.mode2_hz is not None and self.damping2 is not None and self.weight2 is not None \
                    and self.mode2_hz[a] > 0:
                w = float(self.weight2[a])
                second = _filters.second_order(np.ascontiguousarray(Y[:, i]), dt, self.mode2_hz[a], self.damping2[a])
                out[:, i] = (1 - w) * out[:, i] + w * second
        return out

    def _weighted(self, out: FloatArray, Y: FloatArray, dt: float) -> FloatArray:
        """``(1 - w1 - w2) y + w1 mode1(y) + w2 mode2(y)`` per axis (a mode of 0 Hz passes y)."""
        assert self.weight is not None
        for a, i in enumerate(self.axes):
            y = np.ascontiguousarray(Y[:, i])
            w1 = float(self.weight[a])
            m1 = _filters.second_order(y, dt, self.mode_hz[a], self.damping[a]) if self.mode_hz[a] > 0 else y
            col = (1 - w1) * y + w1 * m1
            if self.mode2_hz is not None and self.damping2 is not None and self.weight2 is not None \
                    and self.mode2_hz[a] > 0:
                w2 = float(self.weight2[a])
                col = col + w2 * (_filters.second_order(y, dt, self.mode2_hz[a], self.damping2[a]) - y)
            out[:, i] = col
        return out


@dataclass(frozen=True)
class Asymmetry(_OnOutput):
    """Effect ``asymmetry``: an even part of the response.

    Parameters
    ----------
    axes : tuple of int
        Indices of the outputs it acts on.
    even_fraction : ndarray, shape (len(axes),)
        The coefficient c of each output.
    D : ndarray, shape (n, k)
        The rig's piezoelectric gains, µm/V.
    driver : {"input", "output"}
        The even part of (D U)_i (in the input) or of y_i (in the output).
    power : {2, 3}
        ``2``: c s (x/s)^2; ``3``: ``c s |x/s|^3`` (both even).
    """

    name = "asymmetry"
    axes: tuple[int, ...]
    even_fraction: FloatArray
    D: FloatArray
    driver: str = "input"
    power: int = 2

    def apply(self, t: FloatArray, U: FloatArray, Y: FloatArray, rng: np.random.Generator) -> FloatArray:
        """Add ``c s_i ((D U)_i / s_i)^2`` to output i, with s_i = ``sum_j |D_ij|`` :data:`REFERENCE_V`.

        Parameters
        ----------
        t : ndarray, shape (N,)
            Sample times, s.
        U : ndarray, shape (N, k)
            Voltages at the core, V.
        Y : ndarray, shape (N, n)
            Displacements before the effect, µm (not modified).
        rng : numpy.random.Generator
            Not used (the effect is deterministic).

        Returns
        -------
        ndarray, shape (N, n)
            Displacements after the effect, µm.
        """
        out = Y.copy()
        drive = U @ self.D.T if self.driver == "input" else Y
        for a, i in enumerate(self.axes):
            s = float(np.sum(np.abs(self.D[i]))) * REFERENCE_V
            if self.power == 2:
                out[:, i] += self.even_fraction[a] * s * (drive[:, i] / s) ** 2
            else:
                out[:, i] += self.even_fraction[a] * s * np.abs(drive[:, i] / s) ** 3
        return out


@dataclass(frozen=True)
class Drift(_OnOutput):
    """Effect ``drift``: thermal drift, independent of the input.

    Parameters
    ----------
    axes : tuple of int
        Indices of the outputs it acts on.
    rate_um_per_s : ndarray, shape (len(axes),)
        Ramp rate, µm/s.
    settle_um : ndarray, shape (len(axes),)
        Amplitude of the exponential settling, µm.
    settle_s : float
        Time constant of the settling, s.
    walk_um_per_sqrt_s : ndarray, shape (len(axes),)
        Random-walk intensity, µm/√s.
    signed : bool
        True: ramp and settling as given; False: their sign is drawn per axis.
    poly_um : tuple of float
        A slow polynomial added on every axis: sum_q poly_um[q] (t'/T)^(q+2), t' the time since the
        experiment's first sample and T its duration, µm (empty: none).
    """

    name = "drift"
    axes: tuple[int, ...]
    rate_um_per_s: FloatArray
    settle_um: FloatArray
    settle_s: float
    walk_um_per_sqrt_s: FloatArray
    signed: bool
    poly_um: tuple[float, ...] = ()

    def apply(self, t: FloatArray, U: FloatArray, Y: FloatArray, rng: np.random.Generator) -> FloatArray:
        """Add ramp, settling (times a sign) and random walk, from the experiment's first sample.

        Parameters
        ----------
        t : ndarray, shape (N,)
            Sample times, s.
        U : ndarray, shape (N, k)
            Voltages at the core, V.
        Y : ndarray, shape (N, n)
            Displacements before the effect, µm (not modified).
        rng : numpy.random.Generator
            Draws, per axis, the sign (unless ``signed``) and then the walk's steps.

        Returns
        -------
        ndarray, shape (N, n)
            Displacements after the effect, µm.
        """
        out = Y.copy()
        tt = t - t[0]
        for a, i in enumerate(self.axes):
            sign = 1.0 if self.signed else float(rng.choice([-1.0, 1.0]))
            walk = np.concatenate([[0.0], np.cumsum(rng.standard_normal(tt.size - 1) * np.sqrt(np.diff(tt)))])
            out[:, i] += sign * (self.rate_um_per_s[a] * tt + self.settle_um[a] * (1 - np.exp(-tt / self.settle_s))) \
                + self.walk_um_per_sqrt_s[a] * walk
            if self.poly_um:
                x = tt / max(float(tt[-1]), 1e-12)
                out[:, i] += sign * sum(c * x ** (q + 2) for q, c in enumerate(self.poly_um))
        return out


@dataclass(frozen=True)
class Play(_OnOutput):
    """Effect ``play``: mechanical play (backlash) on the outputs.

    Parameters
    ----------
    axes : tuple of int
        Indices of the outputs it acts on.
    half_width_um : ndarray, shape (len(axes),)
        Half width of the play, µm.
    """

    name = "play"
    axes: tuple[int, ...]
    half_width_um: FloatArray

    def apply(self, t: FloatArray, U: FloatArray, Y: FloatArray, rng: np.random.Generator) -> FloatArray:
        """Each output of :attr:`axes` through the play operator.

        Parameters
        ----------
        t : ndarray, shape (N,)
            Sample times, s.
        U : ndarray, shape (N, k)
            Voltages at the core, V.
        Y : ndarray, shape (N, n)
            Displacements before the effect, µm (not modified).
        rng : numpy.random.Generator
            Not used (the effect is deterministic).

        Returns
        -------
        ndarray, shape (N, n)
            Displacements after the effect, µm.
        """
        out = Y.copy()
        for a, i in enumerate(self.axes):
            out[:, i] = _filters.play(np.ascontiguousarray(Y[:, i]), float(self.half_width_um[a]))
        return out


@dataclass(frozen=True)
class Sensor(_OnOutput):
    """Effect ``sensor``: a nonlinear displacement sensor, y_meas = y + c s (y/s)^3 (odd, cubic).

    Not a piezo effect: like ``play``, an *open-set* effect outside the diagnosis library.

    Parameters
    ----------
    axes : tuple of int
        Indices of the outputs it acts on.
    cubic_fraction : ndarray, shape (len(axes),)
        The coefficient c of each output.
    D : ndarray, shape (n, k)
        The rig's piezoelectric gains, µm/V (s_i = ``sum_j |D_ij|`` :data:`REFERENCE_V`).
    """

    name = "sensor"
    axes: tuple[int, ...]
    cubic_fraction: FloatArray
    D: FloatArray

    def apply(self, t: FloatArray, U: FloatArray, Y: FloatArray, rng: np.random.Generator) -> FloatArray:
        """Each output of :attr:`axes` through the sensor's cubic characteristic.

        Parameters
        ----------
        t : ndarray, shape (N,)
            Sample times, s.
        U : ndarray, shape (N, k)
            Voltages at the core, V.
        Y : ndarray, shape (N, n)
            Displacements before the effect, µm (not modified).
        rng : numpy.random.Generator
            Not used (the effect is deterministic).

        Returns
        -------
        ndarray, shape (N, n)
            Measured displacements, µm.
        """
        out = Y.copy()
        for a, i in enumerate(self.axes):
            s = float(np.sum(np.abs(self.D[i]))) * REFERENCE_V
            out[:, i] += self.cubic_fraction[a] * s * (Y[:, i] / s) ** 3
        return out


#: The log creep law's elements: three per decade from 10 ms to 1000 s (the PI law ΔL(t) = ΔL0 [1 + γ log10(t/t0)]
#: is a step response growing by γ per decade; equal elements spaced evenly in log τ give that within a few %).
LOG_CREEP_TAUS_S = tuple(float(x) for x in np.geomspace(0.01, 1000.0, 16))


def make_creep(table: Mapping[str, Any], config: RigConfig) -> Creep:
    """The creep effect of an ``[[effects]]`` table.

    Parameters
    ----------
    table : mapping
        The ``[[effects]]`` table: ``type``, optional ``axes`` (output names,
        default all), ``enabled``, ``gain_per_decade`` (default 0.015) and
        ``time_constants_s`` (s, default 0.1, 1, 10, 100), ``driver``
        (``input``: (D U)_i, default; ``output``: y_i) and ``law``
        (``elements``, default; ``log``: :data:`LOG_CREEP_TAUS_S`, the
        gain per decade spread over them); or, instead of the gain per
        decade, ``weights``: per axis a list of one weight per time constant.
    config : RigConfig
        The rig (its outputs and D).

    Returns
    -------
    Creep

    Raises
    ------
    FormatError
        A key the effect does not know, named with the closest known key.
    InputError
        An unknown axis, a per-axis value of the wrong length, or a
        time constant that is not positive.
    """
    _check_keys(table, {"gain_per_decade", "time_constants_s", "driver", "law", "weights"})
    axes = _axes(table, config)
    driver = str(table.get("driver", "input"))
    law = str(table.get("law", "elements"))
    if driver not in ("input", "output") or law not in ("elements", "log"):
        raise InputError("effect creep: driver must be input or output, law elements or log")
    gains = _per_axis(table, "gain_per_decade", 0.015, len(axes))
    if law == "log":
        if "time_constants_s" in table:
            raise InputError("effect creep: the log law sets its own time constants")
        taus = LOG_CREEP_TAUS_S
        gains = gains * (np.log10(taus[-1] / taus[0]) / len(taus))  # gamma per decade over the whole bank
    else:
        taus = tuple(float(x) for x in table.get("time_constants_s", (0.1, 1.0, 10.0, 100.0)))
    if not taus or any(not np.isfinite(x) or x <= 0 for x in taus):
        raise InputError("effect creep: time_constants_s must be positive")
    weights = None
    if "weights" in table:
        if "gain_per_decade" in table or law == "log":
            raise InputError("effect creep: weights replace gain_per_decade and the log law; give one of them")
        try:
            weights = np.array(table["weights"], dtype=np.float64)
        except (TypeError, ValueError):
            weights = None
        if weights is None or weights.shape != (len(axes), len(taus)) or not np.all(np.isfinite(weights)):
            raise InputError(f"effect creep: weights must be {len(axes)} lists (one per axis) of "
                             f"{len(taus)} finite numbers (one per time constant)")
    return Creep(axes, gains, taus, config.gain_um_per_v, driver, weights)


def make_dynamics(table: Mapping[str, Any], config: RigConfig) -> Dynamics:
    """The dynamics effect of an ``[[effects]]`` table; the amplifier of input j drives output j.

    Parameters
    ----------
    table : mapping
        The ``[[effects]]`` table: ``type``, optional ``axes`` (output names,
        default all), ``enabled``, ``mode_hz`` (Hz, default 1000), ``damping``
        (default 0.02), ``amplifier_hz`` (Hz, default 3000) and, for a second
        mode in parallel, ``mode2_hz`` (Hz), ``damping2`` (default 0.02) and
        ``weight2`` (its share of the DC gain, default 0.3); ``weight``, the first
        mode's share (default 1 - weight2: nothing passes straight).
    config : RigConfig
        The rig (its outputs, inputs and sample rate).

    Returns
    -------
    Dynamics

    Raises
    ------
    FormatError
        A key the effect does not know, named with the closest known key.
    InputError
        An unknown axis, a per-axis value of the wrong length, mode_hz
        < 0 or at or above the Nyquist frequency, or damping outside (0, 1).
    """
    _check_keys(table, {"mode_hz", "damping", "amplifier_hz", "mode2_hz", "damping2", "weight2", "weight"})
    axes = _axes(table, config)
    mode = _per_axis(table, "mode_hz", 1000.0, len(axes))
    zeta = _per_axis(table, "damping", 0.02, len(axes))
    mode2 = _per_axis(table, "mode2_hz", 0.0, len(axes)) if "mode2_hz" in table else None
    zeta2 = _per_axis(table, "damping2", 0.02, len(axes)) if mode2 is not None else None
    weight2 = _per_axis(table, "weight2", 0.3, len(axes)) if mode2 is not None else None
    if np.any(mode < 0) or np.any(zeta <= 0) or np.any(zeta >= 1):
        raise InputError("effect dynamics: mode_hz must be >= 0 and 0 < damping < 1")
    if mode2 is not None and (np.any(mode2 < 0) or np.any(zeta2 <= 0) or np.any(zeta2 >= 1)  # type: ignore[operator]
                              or np.any(weight2 < 0) or np.any(weight2 > 1)):  # type: ignore[operator]
        raise InputError("effect dynamics: mode2_hz must be >= 0, 0 < damping2 < 1 and 0 <= weight2 <= 1")
    weight = _per_axis(table, "weight", 1.0, len(axes)) if "weight" in table else None
    if weight is not None and (np.any(weight < 0) or np.any(weight > 1)):
        raise InputError("effect dynamics: 0 <= weight <= 1")
    nyquist = config.sample_rate_hz / 2
    if np.any(mode >= nyquist) or (mode2 is not None and np.any(mode2 >= nyquist)):
        raise InputError(f"effect dynamics: mode_hz must be below the Nyquist frequency {nyquist:g} Hz")
    amp = float(table.get("amplifier_hz", 3000.0))
    # the amplifier of input j drives output j (direct transfers)
    inputs = tuple(i for i in axes if i < len(config.inputs))
    return Dynamics(axes, mode, zeta, amp, inputs, mode2, zeta2, weight2, weight)


def make_asymmetry(table: Mapping[str, Any], config: RigConfig) -> Asymmetry:
    """The asymmetry effect of an ``[[effects]]`` table.

    Parameters
    ----------
    table : mapping
        The ``[[effects]]`` table: ``type``, optional ``axes`` (output names,
        default all), ``enabled``, ``even_fraction`` (default 0.04), ``driver``
        (``input``: of (D U)_i, default; ``output``: of y_i) and ``power``
        (2, default, or 3: ``c s |x/s|^3``).
    config : RigConfig
        The rig (its outputs and D).

    Returns
    -------
    Asymmetry

    Raises
    ------
    FormatError
        A key the effect does not know, named with the closest known key.
    InputError
        An unknown axis, a per-axis value of the wrong length.
    """
    _check_keys(table, {"even_fraction", "driver", "power"})
    axes = _axes(table, config)
    driver = str(table.get("driver", "input"))
    power = table.get("power", 2)
    if driver not in ("input", "output") or power not in (2, 3):
        raise InputError("effect asymmetry: driver must be input or output, power 2 or 3")
    return Asymmetry(axes, _per_axis(table, "even_fraction", 0.04, len(axes)), config.gain_um_per_v, driver, int(power))


def make_drift(table: Mapping[str, Any], config: RigConfig) -> Drift:
    """The drift effect of an ``[[effects]]`` table.

    Parameters
    ----------
    table : mapping
        The ``[[effects]]`` table: ``type``, optional ``axes`` (output names,
        default all), ``enabled``, ``rate_um_per_s`` (µm/s, default 0.003),
        ``settle_um`` (µm, default 0.05), ``settle_s`` (s, default 30),
        ``walk_um_per_sqrt_s`` (µm/√s, default 0.001), ``signed``
        (default false) and ``poly_um`` (µm, coefficients of a slow
        polynomial from the quadratic term up, default none).
    config : RigConfig
        The rig (its outputs).

    Returns
    -------
    Drift

    Raises
    ------
    FormatError
        A key the effect does not know, named with the closest known key.
    InputError
        An unknown axis, a per-axis value of the wrong length, or
        settle_s not positive.
    """
    _check_keys(table, {"rate_um_per_s", "settle_um", "settle_s", "walk_um_per_sqrt_s", "signed", "poly_um"})
    axes = _axes(table, config)
    settle_s = float(table.get("settle_s", 30.0))
    if settle_s <= 0:
        raise InputError("effect drift: settle_s must be positive")
    return Drift(axes, _per_axis(table, "rate_um_per_s", 0.003, len(axes)),
                 _per_axis(table, "settle_um", 0.05, len(axes)), settle_s,
                 _per_axis(table, "walk_um_per_sqrt_s", 0.001, len(axes)), bool(table.get("signed", False)),
                 tuple(float(c) for c in table.get("poly_um", ())))


def make_play(table: Mapping[str, Any], config: RigConfig) -> Play:
    """The play effect of an ``[[effects]]`` table.

    Parameters
    ----------
    table : mapping
        The ``[[effects]]`` table: ``type``, optional ``axes`` (output names,
        default all), ``enabled`` and ``half_width_um`` (µm, default 0.2).
    config : RigConfig
        The rig (its outputs).

    Returns
    -------
    Play

    Raises
    ------
    FormatError
        A key the effect does not know, named with the closest known key.
    InputError
        An unknown axis, a per-axis value of the wrong length.
    """
    _check_keys(table, {"half_width_um"})
    axes = _axes(table, config)
    return Play(axes, _per_axis(table, "half_width_um", 0.2, len(axes)))


def make_sensor(table: Mapping[str, Any], config: RigConfig) -> Sensor:
    """The sensor-nonlinearity effect of an ``[[effects]]`` table.

    Parameters
    ----------
    table : mapping
        The ``[[effects]]`` table: ``type``, optional ``axes`` (output names,
        default all), ``enabled`` and ``cubic_fraction`` (default 0.02).
    config : RigConfig
        The rig (its outputs and D).

    Returns
    -------
    Sensor

    Raises
    ------
    FormatError
        A key the effect does not know, named with the closest known key.
    InputError
        An unknown axis, a per-axis value of the wrong length.
    """
    _check_keys(table, {"cubic_fraction"})
    axes = _axes(table, config)
    return Sensor(axes, _per_axis(table, "cubic_fraction", 0.02, len(axes)), config.gain_um_per_v)


#: The one registry of effect types, by the ``type`` key of an ``[[effects]]``
#: table; rigs, augmented models and diagnose all read it.
EFFECTS: dict[str, EffectFactory] = {"creep": make_creep, "dynamics": make_dynamics, "asymmetry": make_asymmetry,
                                     "drift": make_drift, "play": make_play, "sensor": make_sensor}


def builds(table: Mapping[str, Any], types: Sequence[str] | None = None) -> bool:
    """Whether :func:`build_effects` builds an effect of ``table``: enabled and, with ``types``, of one of them.

    Parameters
    ----------
    table : mapping
        An ``[[effects]]`` table.
    types : sequence of str, optional
        The types built; default all.

    Returns
    -------
    bool
    """
    return bool(table.get("enabled", True)) and (types is None or str(table.get("type")) in types)


def build_effects(tables: Sequence[Mapping[str, Any]], config: RigConfig, *,
                  types: Sequence[str] | None = None) -> tuple[Effect, ...]:
    """The effects of ``[[effects]]`` tables, in order.

    Parameters
    ----------
    tables : sequence of mapping
        The tables, each with a ``type`` among :data:`EFFECTS`.
    config : RigConfig
        The rig they act on.
    types : sequence of str, optional
        Only these types are built; default all.

    Returns
    -------
    tuple of Effect
        One effect per table; disabled ones (``enabled = false``) and, with
        ``types``, the types not listed are left out.

    Raises
    ------
    FormatError
        A key a table's effect does not know.
    InputError
        An unknown type, or a value its factory refuses.
    """
    out = []
    for table in tables:
        kind = str(table.get("type"))
        if not builds(table, types):
            continue
        factory = EFFECTS.get(kind)
        if factory is None:
            raise InputError(f"{config.name}: unknown effect type {kind!r} (known: {', '.join(sorted(EFFECTS))})")
        out.append(factory(table, config))
    return tuple(out)


def apply_chain(effects: Sequence[Effect], params: BoucWenParams, t: FloatArray, U: FloatArray,
                rng: np.random.Generator) -> tuple[FloatArray, FloatArray]:
    """Effects on the voltages, the Bouc-Wen core (Eq. 4), effects on the displacements, in order.

    Parameters
    ----------
    effects : sequence of Effect
        The effects, applied in order.
    params : BoucWenParams
        The core.
    t : ndarray, shape (N,)
        Sample times, s.
    U : ndarray, shape (N, k)
        Applied voltages, V.
    rng : numpy.random.Generator
        Passed to every effect.

    Returns
    -------
    U_core : ndarray, shape (N, k)
        The voltages the core saw, V.
    Y : ndarray, shape (N, n)
        The displacements, µm.

    Raises
    ------
    InputError
        Voltages the core cannot take (see :func:`mbwpipe.model.simulate`).
    """
    U_core = apply_inputs(effects, t, U, rng)
    return U_core, apply_outputs(effects, t, U_core, simulate(params, U_core), rng)


def apply_inputs(effects: Sequence[Effect], t: FloatArray, U: FloatArray, rng: np.random.Generator) -> FloatArray:
    """The voltages the core sees: each effect's :meth:`Effect.apply_input`, in order (first half of the chain).

    Parameters
    ----------
    effects : sequence of Effect
        The effects.
    t : ndarray, shape (N,)
        Sample times, s.
    U : ndarray, shape (N, k)
        Applied voltages, V.
    rng : numpy.random.Generator
        Passed to every effect.

    Returns
    -------
    ndarray, shape (N, k)
        Voltages at the core, V.
    """
    for effect in effects:
        U = effect.apply_input(t, U, rng)
    return U


def apply_outputs(effects: Sequence[Effect], t: FloatArray, U_core: FloatArray, Y: FloatArray,
                  rng: np.random.Generator) -> FloatArray:
    """The displacements after each effect's :meth:`Effect.apply`, in order (second half of the chain).

    Parameters
    ----------
    effects : sequence of Effect
        The effects.
    t : ndarray, shape (N,)
        Sample times, s.
    U_core : ndarray, shape (N, k)
        Voltages at the core, V.
    Y : ndarray, shape (N, n)
        The core's displacements, µm.
    rng : numpy.random.Generator
        Passed to every effect.

    Returns
    -------
    ndarray, shape (N, n)
        The displacements, µm.
    """
    return output_stages(effects, t, U_core, Y, rng)[-1]


def output_stages(effects: Sequence[Effect], t: FloatArray, U_core: FloatArray, Y: FloatArray,
                  rng: np.random.Generator) -> list[FloatArray]:
    """The displacements before and after each effect's :meth:`Effect.apply`, in order.

    Parameters
    ----------
    effects : sequence of Effect
        The effects.
    t : ndarray, shape (N,)
        Sample times, s.
    U_core : ndarray, shape (N, k)
        Voltages at the core, V.
    Y : ndarray, shape (N, n)
        The core's displacements, µm.
    rng : numpy.random.Generator
        Passed to every effect.

    Returns
    -------
    list of ndarray
        ``len(effects) + 1`` arrays of shape (N, n), µm: ``Y``, then the output after each effect (the last is
        :func:`apply_outputs`'s).
    """
    out = [Y]
    for effect in effects:
        out.append(effect.apply(t, U_core, out[-1], rng))
    return out
