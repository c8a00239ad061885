"""Reference trajectories for the compensator (paper Sec. VI-C, VI-D).

- ``triangles``: one experiment per output axis i, a triangle of amplitude
  a_i at 0.4 Hz for 3 periods on that axis, the others at 0 µm (Fig. 9,
  Table I "after").  The paper uses ±20 µm on x and y, ±3 µm on z; for other
  systems a_i is 20/55 of the model's stroke on output i at ±200 V (the
  paper's x ratio: 20 µm reference for a 55 µm stroke).
- ``lissajous``: x_ref = 20 sin(2 pi 0.4 t), y_ref = 20 sin(2 pi 0.3 t) µm
  on the first two outputs (the others at 0), 10 s, one full figure
  (Fig. 10); for a one-output system the 0.4 Hz sine alone.
- ``fast``: scan rates, where the bending mode and the amplifier matter as much as the hysteresis (beyond
  the paper): ``lissajous_fast``, x = 15 sin(2 pi 100 t), y = 15 sin(2 pi 75 t) µm for 0.4 s (ten
  figures), and ``raster_fast``, a 25 Hz raster line: x a triangle of ±15 µm through its harmonics 1, 3
  and 5 (up to 125 Hz; the sharp turns of a true triangle would ask for unbounded bandwidth), y advancing
  from 0 to 15 µm over the 0.4 s (ten lines).  Both start and end at rest: the amplitude rises as sin^2
  over the first 40 ms (one Lissajous figure) and falls so over the last, so that the reference's velocity
  and acceleration are 0 at both ends (a velocity step would ring the bending mode whatever the
  compensator).  For systems without x,
  y outputs the amplitudes are 15/20 of the triangles' (:func:`triangle_amplitudes`).
- a CSV file (:mod:`mbwpipe.formats.reference`).

Every reference starts at its value at t = 0 (0 µm for the built-ins).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .dynamics import DynamicModel, simulate_dynamic
from .errors import InputError
from .model import BoucWenParams, simulate
from .protocols import sine, triangle

FloatArray = NDArray[np.float64]
PAPER_AMPLITUDES_UM = {"x": 20.0, "y": 20.0, "z": 3.0}  # Sec. VI-C
BUILTIN = ("triangles", "lissajous", "paper", "fast")
FAST_AMPLITUDE_UM = 15.0  # the fast references' peak on x and y (the paper's scans use 20 µm at 0.4 Hz)
FAST_DURATION_S = 0.4
FAST_RAMP_S = 0.04  # the fast references' amplitude rises as sin^2 over this time


@dataclass(frozen=True)
class Reference:
    """A named reference: times (N,) s and desired outputs (N, n) µm.

    Parameters
    ----------
    name : str
        Its name (the run log's experiment name).
    t : ndarray, shape (N,)
        Times, s.
    R : ndarray, shape (N, n)
        Desired outputs, µm.
    description : str
        One line for reports.
    """

    name: str
    t: FloatArray
    R: FloatArray
    description: str = ""


def _time(duration_s: float, rate_hz: float) -> FloatArray:
    return np.arange(int(round(duration_s * rate_hz)) + 1, dtype=np.float64) / rate_hz


def model_strokes(params: BoucWenParams | DynamicModel, *, amplitude_v: float = 200.0) -> FloatArray:
    """Peak-to-peak of each output i, µm, on the model's ±amplitude 0.4 Hz loop of input min(i, k-1).

    Parameters
    ----------
    params : BoucWenParams or DynamicModel
        The model (one with dynamics is simulated at its own sample time, from rest).
    amplitude_v : float
        Peak voltage of the loop, V.

    Returns
    -------
    ndarray, shape (n,)
        The strokes, µm.
    """
    rate_hz = 1.0 / params.sample_time_s if isinstance(params, DynamicModel) and params.order else 1000.0
    t = _time(2.5, rate_hz)
    out = np.zeros(params.n_outputs)
    for i in range(params.n_outputs):
        j = min(i, params.n_inputs - 1)
        U = np.zeros((t.size, params.n_inputs))
        U[:, j] = triangle(t, amplitude=amplitude_v, frequency_hz=0.4)
        Y = (simulate_dynamic(params, U) if isinstance(params, DynamicModel) else simulate(params, U))
        out[i] = float(np.ptp(Y[:, i]))
    return out


def triangle_amplitudes(params: BoucWenParams | DynamicModel) -> FloatArray:
    """Amplitude per output, µm: the paper's where the outputs are x, y, z, else 20/55 of the stroke.

    Parameters
    ----------
    params : BoucWenParams
        The model (its output names; its strokes at ±200 V otherwise).

    Returns
    -------
    ndarray, shape (n,)
        Triangle amplitudes, µm (Sec. VI-C: 20, 20, 3 µm for x, y, z).
    """
    if set(params.outputs) == set(PAPER_AMPLITUDES_UM) and params.n_outputs == 3:
        return np.array([PAPER_AMPLITUDES_UM[o] for o in params.outputs])
    return 20.0 / 55.0 * model_strokes(params)


def triangles(params: BoucWenParams | DynamicModel, *, rate_hz: float = 1e4, amplitudes_um: FloatArray | None = None,
              frequency_hz: float = 0.4, periods: int = 3) -> list[Reference]:
    """One triangle reference per output axis, the others at 0 µm (Fig. 9).

    Parameters
    ----------
    params : BoucWenParams
        The model (output names; default amplitudes).
    rate_hz : float
        Sample rate, Hz.
    amplitudes_um : array_like, shape (n,), optional
        Peak per output, µm; default :func:`triangle_amplitudes`.
    frequency_hz : float
        Triangle frequency, Hz.
    periods : int
        Number of periods.

    Returns
    -------
    list of Reference
        ``tri_<output>``, one per output.
    """
    amps = triangle_amplitudes(params) if amplitudes_um is None else np.asarray(amplitudes_um, dtype=float)
    t = _time(periods / frequency_hz, rate_hz)
    out = []
    for i, name in enumerate(params.outputs):
        R = np.zeros((t.size, params.n_outputs))
        R[:, i] = triangle(t, amplitude=float(amps[i]), frequency_hz=frequency_hz)
        out.append(Reference(f"tri_{name}", t, R, f"triangle ±{amps[i]:g} µm, {frequency_hz:g} Hz on {name}"))
    return out


def lissajous(params: BoucWenParams | DynamicModel, *, rate_hz: float = 1e4, amplitude_um: float = 20.0) -> Reference:
    """The paper's Lissajous scan (Fig. 10) on the first two outputs.

    Parameters
    ----------
    params : BoucWenParams
        The model (number of outputs).
    rate_hz : float
        Sample rate, Hz.
    amplitude_um : float
        Peak of both sines, µm.

    Returns
    -------
    Reference
        ``lissajous``: 0.4 Hz on the first output, 0.3 Hz on the second, 10 s.
    """
    t = _time(10.0, rate_hz)
    R = np.zeros((t.size, params.n_outputs))
    R[:, 0] = sine(t, amplitude=amplitude_um, frequency_hz=0.4)
    if params.n_outputs > 1:
        R[:, 1] = sine(t, amplitude=amplitude_um, frequency_hz=0.3)
    return Reference("lissajous", t, R, f"Lissajous {amplitude_um:g} µm at 0.4 / 0.3 Hz")


def fast(params: BoucWenParams | DynamicModel, *, rate_hz: float = 1e4, duration_s: float = FAST_DURATION_S) -> list[Reference]:
    """The scan-rate references: a 100/75 Hz Lissajous and a 25 Hz raster line (see the module's docstring).

    Parameters
    ----------
    params : BoucWenParams
        The model (output names; amplitudes for systems other than x, y, z).
    rate_hz : float
        Sample rate, Hz.
    duration_s : float
        Length of each, s.

    Returns
    -------
    list of Reference
        ``lissajous_fast`` and ``raster_fast``.
    """
    t = _time(duration_s, rate_hz)
    # from rest to rest: zero velocity and acceleration at both ends
    env = np.sin(0.5 * np.pi * np.clip(np.minimum(t, t[-1] - t) / FAST_RAMP_S, 0.0, 1.0)) ** 2
    amps = triangle_amplitudes(params) * (FAST_AMPLITUDE_UM / 20.0)
    if set(params.outputs) >= {"x", "y"}:
        amps = np.array([FAST_AMPLITUDE_UM if o in ("x", "y") else a for o, a in zip(params.outputs, amps)])
    n = params.n_outputs
    R = np.zeros((t.size, n))
    R[:, 0] = env * sine(t, amplitude=float(amps[0]), frequency_hz=100.0)
    if n > 1:
        R[:, 1] = env * sine(t, amplitude=float(amps[1]), frequency_hz=75.0)
    liss = Reference("lissajous_fast", t, R, f"Lissajous {amps[0]:g} µm at 100 / 75 Hz")
    R = np.zeros((t.size, n))
    line = 25.0
    for h in (1, 3, 5):  # the triangle's Fourier series, 8 / pi^2 sum (-1)^((h-1)/2) sin(h w t) / h^2
        R[:, 0] += 8.0 / np.pi ** 2 * (-1) ** ((h - 1) // 2) / h ** 2 * np.sin(2 * np.pi * h * line * t)
    R[:, 0] *= float(amps[0]) * env
    if n > 1:  # the slow axis advances from rest to rest
        R[:, 1] = float(amps[1]) * (t / t[-1] - np.sin(2 * np.pi * t / t[-1]) / (2 * np.pi))
    raster = Reference("raster_fast", t, R, f"raster line ±{amps[0]:g} µm at {line:g} Hz (harmonics 1, 3, 5)")
    return [liss, raster]


def builtin(name: str, params: BoucWenParams | DynamicModel, *, rate_hz: float = 1e4) -> list[Reference]:
    """A built-in reference set: ``triangles``, ``lissajous``, ``paper`` (both) or ``fast``.

    Parameters
    ----------
    name : str
        The set's name.
    params : BoucWenParams
        The model the references are for.
    rate_hz : float
        Sample rate, Hz.

    Returns
    -------
    list of Reference

    Raises
    ------
    InputError
        An unknown name.
    """
    if name == "triangles":
        return triangles(params, rate_hz=rate_hz)
    if name == "lissajous":
        return [lissajous(params, rate_hz=rate_hz)]
    if name == "paper":
        return triangles(params, rate_hz=rate_hz) + [lissajous(params, rate_hz=rate_hz)]
    if name == "fast":
        return fast(params, rate_hz=rate_hz)
    raise InputError(f"unknown reference {name!r}: give a CSV file or one of {', '.join(BUILTIN)}")


def resolve(items: Sequence[str], params: BoucWenParams | DynamicModel, *, rate_hz: float) -> list[Reference]:
    """References from names of built-in sets (:data:`BUILTIN`) and reference CSV files, in order.

    Parameters
    ----------
    items : sequence of str
        Each a built-in name or the path of a reference CSV (:mod:`mbwpipe.formats.reference`).
    params : BoucWenParams or DynamicModel
        The model (outputs, and strokes for the built-in amplitudes: :func:`model_strokes`).
    rate_hz : float
        Sample rate of the built-in references, Hz.

    Returns
    -------
    list of Reference

    Raises
    ------
    InputError, FormatError
        An unreadable or mismatched CSV file.
    """
    from .formats.reference import read_reference_csv

    refs: list[Reference] = []
    for item in items:
        if item in BUILTIN:
            refs.extend(builtin(item, params, rate_hz=rate_hz))
        else:
            name, t, R = read_reference_csv(item, params.outputs)
            refs.append(Reference(name, t, R, f"from {Path(item).name}"))
    return refs
