"""Records of a diagnosis: each experiment with the classical model's output, what moves, what is kept.

A record is *fast* when its characteristic frequency exceeds ``FAST_HZ``,
a *hold* when it has plateaus of at least ``HOLD_MIN_S`` away from 0 V.  The
samples before the first turning point (the start-up segment, where a real
rig's initial hysteresis state is unknown) are left out of every fit and
score (``keep``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .._arrays import mean_rate_hz
from ..formats.recording import Recording
from ..model import BoucWenParams, simulate
from ..paths import turning_points

FloatArray = NDArray[np.float64]
FAST_HZ = 5.0  # records above this characteristic frequency test dynamics
SLOW_RATE_HZ = 250.0  # slow records are thinned to about this rate for fitting
HOLD_MIN_S = 1.0  # a plateau at least this long makes a record a hold
STILL_RTOL = 1e-9  # an input step below this fraction of its scale is no movement
TURN_FRACTION = 0.05  # turning points: reversals by at least this fraction of the input's range
LINEAR_CORE = "linear core y = D u (least squares, no hysteresis)"  # what a diagnosis without a model starts from


@dataclass(frozen=True)
class Record:
    """One experiment prepared for the diagnosis.

    Parameters
    ----------
    name : str
        The experiment's name.
    t : ndarray, shape (N,)
        Times, s.
    U : ndarray, shape (N, k)
        Inputs, V.
    Y : ndarray, shape (N, n)
        Measured outputs, µm.
    excited : tuple of int
        Indices of the inputs that move.
    fast : bool
        Above ``FAST_HZ``.
    hold : bool
        Has plateaus of at least ``HOLD_MIN_S``.
    keep : ndarray of bool, shape (N,)
        Samples used for fitting and scoring (the start-up segment excluded).
    Ymodel : ndarray, shape (N, n)
        The classical model's outputs, µm.
    """

    name: str
    t: FloatArray
    U: FloatArray
    Y: FloatArray
    excited: tuple[int, ...]
    fast: bool
    hold: bool
    keep: NDArray[np.bool_]  # samples used for fitting and scoring (start-up segment excluded)
    Ymodel: FloatArray


def _char_frequency(t: FloatArray, U: FloatArray) -> float:
    """Typical rate over twice the peak-to-peak: the frequency of an equivalent triangle, Hz."""
    ptp = np.ptp(U, axis=0)
    j = int(np.argmax(ptp))
    if ptp[j] <= 0:
        return 0.0
    rate = np.abs(np.diff(U[:, j])) / np.diff(t)
    return float(np.percentile(rate, 90) / (2 * ptp[j]))


def _is_hold(t: FloatArray, U: FloatArray) -> bool:
    """Has plateaus: long stretches (>= 1 s) where no input moves while some input is away from 0."""
    still = np.all(np.abs(np.diff(U, axis=0)) <= STILL_RTOL * max(1.0, float(np.abs(U).max())), axis=1)
    if not still.any():
        return False
    dt = np.diff(t)
    run = 0.0
    for s, d in zip(still, dt):
        run = run + d if s else 0.0
        if run >= HOLD_MIN_S:
            return True
    return False


def _start_mask(U: FloatArray, excited: tuple[int, ...]) -> NDArray[np.bool_]:
    keep = np.ones(U.shape[0], dtype=bool)
    if not excited:
        return keep
    j = excited[0]
    tp = turning_points(U[:, j], threshold=TURN_FRACTION * float(np.ptp(U[:, j])))
    if tp.size:
        keep[: int(tp[0])] = False
    return keep


def records(rec: Recording, params: BoucWenParams) -> list[Record]:
    """Every experiment of ``rec`` as a :class:`Record`, with the output of the classical model ``params``.

    Parameters
    ----------
    rec : Recording
        The recording.
    params : BoucWenParams
        The classical model.

    Returns
    -------
    list of Record
    """
    out = []
    for e in rec.experiments:
        moved = rec.moved_inputs(e)
        fast = _char_frequency(e.t, e.U) > FAST_HZ
        hold = _is_hold(e.t, e.U)
        Ym = simulate(params, e.U)
        keep = _start_mask(e.U, tuple(rec.inputs.index(m) for m in moved))
        out.append(Record(e.name, e.t, e.U, e.Y, tuple(rec.inputs.index(m) for m in moved), fast, hold, keep, Ym))
    return out


def linear_core(rec: Recording) -> BoucWenParams:
    """A classical model without hysteresis, for a recording that has none identified: ``y = D u``.

    ``D`` (n, k) µm/V by least squares over every sample of every experiment, each experiment with its own
    offset (its unknown start-up state); ``A = B = Gamma = 0`` (the hysteresis state stays 0).  For a device
    :func:`mbwpipe.identify.identify` refuses (a loop that is not a rate-independent hysteresis: a bending mode
    driven through its resonance), so that the diagnosis can still say what the output is.  An input that
    never moves gets a zero column.

    Parameters
    ----------
    rec : Recording
        The recording.

    Returns
    -------
    BoucWenParams
        The linear core, with the recording's input and output names.
    """
    # an offset per experiment: the least squares of the signals less their experiment's mean
    U = np.vstack([e.U - np.mean(e.U, axis=0) for e in rec.experiments])
    Y = np.vstack([e.Y - np.mean(e.Y, axis=0) for e in rec.experiments])
    D = np.ascontiguousarray(np.linalg.lstsq(U, Y, rcond=None)[0].T)
    zero = np.zeros(D.shape)
    return BoucWenParams(D=D, A=zero, B=zero, Gamma=zero, inputs=rec.inputs, outputs=rec.outputs)


def noise_floor(records: Sequence[Record]) -> FloatArray:
    """Per-output white-noise RMS, µm: the first-difference estimator on the residual of the slow records.

    Parameters
    ----------
    records : sequence of Record
        The records (the fast ones are used only when there is no slow one).

    Returns
    -------
    ndarray, shape (n,)
        Noise RMS per output, µm (at least 1e-6).
    """
    n = records[0].Y.shape[1]
    parts: list[list[FloatArray]] = [[] for _ in range(n)]
    for r in records:
        if r.fast:
            continue
        res = r.Y - r.Ymodel
        d = np.diff(res, axis=0)
        for i in range(n):
            parts[i].append(d[:, i])
    if not parts[0]:
        for r in records:
            d = np.diff(r.Y - r.Ymodel, axis=0)
            for i in range(n):
                parts[i].append(d[:, i])
    sig = np.array([1.4826 * np.median(np.abs(np.concatenate(p))) / np.sqrt(2) for p in parts])
    return np.maximum(sig, 1e-6)


def thin_slice(r: Record) -> slice:
    """The samples of a record used for fitting: every sample of a fast record, about ``SLOW_RATE_HZ`` of a slow one.

    Parameters
    ----------
    r : Record
        The record.

    Returns
    -------
    slice
    """
    if r.fast:
        return slice(None)
    rate = mean_rate_hz(r.t)
    step = max(1, int(round(rate / SLOW_RATE_HZ)))
    return slice(None, None, step)
