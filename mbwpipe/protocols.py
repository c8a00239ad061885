"""Characterisation protocols: versioned definitions of the experiments to run.

A suite is a list of :class:`ExperimentSpec`; each drives some inputs with a
waveform (the others stay at 0 V) for a duration at a sample rate.  The
``paper`` suite (``SUITE_VERSION`` 1) is the protocol of paper Sec. VI-B-1
plus what identification needs beyond it:

- ``major_<j>``: triangle ±200 V, 0.4 Hz, 3 periods on input j alone (the
  paper's characterisation, Fig. 6);
- ``minor_<j>``: triangle ±100 V, 0.4 Hz, 3 periods (the internal loops used
  for validation, Fig. 8);
- ``multi_u`` (k >= 2): every input at once, U_j = 150 sin(2 pi f_j t) V with
  f = 0.4, 0.3, 0.5 Hz (then 0.35, 0.45, 0.25 ... for more inputs), 10 s.
  One-input-at-a-time data cannot separate D_ij from A_ij (i != j); moving
  every pair of inputs together resolves the split.

The ``standard`` suite adds holds and fast triangles (:func:`standard_suite`).
Two suites exercise what other labs record instead of the paper's
protocol: ``multisine`` (every input at once, random-phase multisines, no
one-input experiment, :func:`multisine_suite`) and ``unipolar`` (0 to
+amplitude drives only, as for a unipolar amplifier, :func:`unipolar_suite`).
Every waveform starts at 0 V going up (a multisine starts where its tones
put it, reached by a 0.5 s ramp from 0 V).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .errors import InputError

SUITE_VERSION = 1
MULTI_FREQUENCIES_HZ = (0.4, 0.3, 0.5, 0.35, 0.45, 0.25, 0.55, 0.2, 0.6, 0.15, 0.65, 0.1)

FloatArray = NDArray[np.float64]


def triangle(t: FloatArray, *, amplitude: float, frequency_hz: float) -> FloatArray:
    """Symmetric triangle of peak ``amplitude`` starting at 0 going up.

    Parameters
    ----------
    t : array_like, shape (N,)
        Times, s.
    amplitude : float
        Peak, in the unit wanted (V for commands, µm for references).
    frequency_hz : float
        Frequency, Hz.

    Returns
    -------
    ndarray, shape (N,)
        The waveform at ``t``.
    """
    phase = np.mod(np.asarray(t, dtype=np.float64) * frequency_hz, 1.0)
    return amplitude * np.where(phase < 0.25, 4 * phase, np.where(phase < 0.75, 2 - 4 * phase, 4 * phase - 4))


def sine(t: FloatArray, *, amplitude: float, frequency_hz: float) -> FloatArray:
    """``amplitude * sin(2 pi f t)``.

    Parameters
    ----------
    t : array_like, shape (N,)
        Times, s.
    amplitude : float
        Peak, in the unit wanted (V for commands, µm for references).
    frequency_hz : float
        Frequency f, Hz.

    Returns
    -------
    ndarray, shape (N,)
        The waveform at ``t``.
    """
    return amplitude * np.sin(2 * np.pi * frequency_hz * np.asarray(t, dtype=np.float64))


def unipolar_triangle(t: FloatArray, *, amplitude: float, frequency_hz: float) -> FloatArray:
    """Triangle between 0 and ``amplitude`` starting at 0 going up.

    Parameters
    ----------
    t : array_like, shape (N,)
        Times, s.
    amplitude : float
        Maximum, in the unit wanted (V for commands, µm for references).
    frequency_hz : float
        Frequency, Hz.

    Returns
    -------
    ndarray, shape (N,)
        The waveform at ``t``.
    """
    return 0.5 * amplitude * (1.0 + triangle(np.asarray(t, dtype=np.float64) - 0.25 / frequency_hz,
                                             amplitude=1.0, frequency_hz=frequency_hz))


def unipolar_sine(t: FloatArray, *, amplitude: float, frequency_hz: float) -> FloatArray:
    """``amplitude (1 - cos(2 pi f t)) / 2``: between 0 and ``amplitude``, starting at 0.

    Parameters
    ----------
    t : array_like, shape (N,)
        Times, s.
    amplitude : float
        Maximum, in the unit wanted (V for commands, µm for references).
    frequency_hz : float
        Frequency f, Hz.

    Returns
    -------
    ndarray, shape (N,)
        The waveform at ``t``.
    """
    return 0.5 * amplitude * (1.0 - np.cos(2 * np.pi * frequency_hz * np.asarray(t, dtype=np.float64)))


MULTISINE_TONES = 12  # tones at 1..12 x the base frequency
MULTISINE_RAMP_S = 0.5  # ramp from 0 V to the multisine's first value


def multisine(t: FloatArray, *, amplitude: float, frequency_hz: float, phase_seed: int) -> FloatArray:
    """Random-phase multisine of peak ``amplitude``: tones at 1..MULTISINE_TONES x ``frequency_hz``.

    Phases come from ``numpy.random.default_rng(phase_seed)``; the sum is
    scaled so that its peak over one base period is ``amplitude``.  The
    first :data:`MULTISINE_RAMP_S` seconds ramp from 0 V to the multisine
    (which is evaluated at ``t - MULTISINE_RAMP_S``).

    Parameters
    ----------
    t : array_like, shape (N,)
        Times, s.
    amplitude : float
        Peak over one base period, in the unit wanted (V for commands, µm
        for references).
    frequency_hz : float
        Base frequency, Hz.
    phase_seed : int
        Seed of the tones' phases.

    Returns
    -------
    ndarray, shape (N,)
        The waveform at ``t``.
    """
    tt = np.asarray(t, dtype=np.float64)
    phases = np.random.default_rng(phase_seed).uniform(0.0, 2 * np.pi, MULTISINE_TONES)
    harmonics = np.arange(1, MULTISINE_TONES + 1)

    def raw(x: FloatArray) -> FloatArray:
        return np.sin(2 * np.pi * frequency_hz * np.multiply.outer(x, harmonics) + phases).sum(axis=-1)

    period = np.linspace(0.0, 1.0 / frequency_hz, 4096, endpoint=False)
    scale = amplitude / float(np.max(np.abs(raw(period))))
    body = scale * raw(tt - MULTISINE_RAMP_S)
    start = scale * float(raw(np.zeros(1))[0])
    return np.where(tt < MULTISINE_RAMP_S, start * tt / MULTISINE_RAMP_S, body)


#: waveforms set by an amplitude (V) and a frequency (Hz) alone
PERIODIC = {"triangle": triangle, "sine": sine, "unipolar_triangle": unipolar_triangle, "unipolar_sine": unipolar_sine}


def plateaus(t: FloatArray, *, levels_v: Sequence[float], hold_s: float, ramp_v_per_s: float) -> FloatArray:
    """Plateaus at ``levels_v`` (starting at the first), each held ``hold_s``, joined by ramps of ``ramp_v_per_s``.

    Parameters
    ----------
    t : array_like, shape (N,)
        Times, s; after the last plateau the waveform stays at the last level.
    levels_v : sequence of float
        The plateaus' levels, V.
    hold_s : float
        Time each level is held, s.
    ramp_v_per_s : float
        Slope of the ramps between levels, V/s.

    Returns
    -------
    ndarray, shape (N,)
        The waveform at ``t``, V.
    """
    times, values = [0.0], [float(levels_v[0])]
    for a, b in zip(levels_v[:-1], levels_v[1:]):
        times += [times[-1] + hold_s, times[-1] + hold_s + abs(b - a) / ramp_v_per_s]
        values += [float(a), float(b)]
    times.append(times[-1] + hold_s)
    values.append(float(levels_v[-1]))
    return np.interp(np.asarray(t, dtype=np.float64), times, values)


def plateau_duration(levels_v: Sequence[float], hold_s: float, ramp_v_per_s: float) -> float:
    """Duration of :func:`plateaus` with the same arguments: every hold and every ramp.

    Parameters
    ----------
    levels_v : sequence of float
        The plateaus' levels, V.
    hold_s : float
        Time each level is held, s.
    ramp_v_per_s : float
        Slope of the ramps between levels, V/s.

    Returns
    -------
    float
        The duration, s.
    """
    return len(levels_v) * hold_s + sum(abs(b - a) for a, b in zip(levels_v[:-1], levels_v[1:])) / ramp_v_per_s


@dataclass(frozen=True)
class Drive:
    """The waveform on one input.

    ``shape`` is ``triangle``, ``sine``, ``plateaus``, ``unipolar_triangle``,
    ``unipolar_sine`` or ``multisine``.  For ``plateaus`` the levels are
    ``0, +amplitude, -amplitude, 0`` V, each held ``hold_s``, with ramps of
    ``ramp_v_per_s`` between them; a ``multisine`` draws its phases from
    ``phase_seed``.  Calling a drive on times ``t`` (N,) s gives its
    waveform (N,) V.

    Parameters
    ----------
    input_index : int
        Index of the driven input.
    shape : str
        The waveform, one of the above.
    amplitude_v : float
        Peak (unipolar shapes: maximum) voltage, V.
    frequency_hz : float
        Frequency of the periodic shapes and base frequency of a multisine, Hz.
    hold_s : float
        Hold time of each plateau, s (``plateaus``).
    ramp_v_per_s : float
        Slope of the ramps between plateaus, V/s (``plateaus``).
    phase_seed : int
        Seed of a multisine's phases.
    """

    input_index: int
    shape: str
    amplitude_v: float
    frequency_hz: float = 0.0
    hold_s: float = 0.0
    ramp_v_per_s: float = 0.0
    phase_seed: int = 0

    @property
    def levels_v(self) -> tuple[float, ...]:
        """The levels of ``plateaus``, V: ``(0, +amplitude_v, -amplitude_v, 0)``."""
        return (0.0, self.amplitude_v, -self.amplitude_v, 0.0)

    def __call__(self, t: FloatArray) -> FloatArray:
        periodic = PERIODIC.get(self.shape)
        if periodic is not None:
            return periodic(t, amplitude=self.amplitude_v, frequency_hz=self.frequency_hz)
        if self.shape == "plateaus":
            return plateaus(t, levels_v=self.levels_v, hold_s=self.hold_s, ramp_v_per_s=self.ramp_v_per_s)
        if self.shape == "multisine":
            return multisine(t, amplitude=self.amplitude_v, frequency_hz=self.frequency_hz, phase_seed=self.phase_seed)
        raise InputError(f"unknown waveform shape {self.shape!r}")


@dataclass(frozen=True)
class ExperimentSpec:
    """One experiment of a suite.

    Parameters
    ----------
    name : str
        The experiment's name in the recording.
    kind : str
        Its label (``major``, ``minor``, ``multi``, ``hold``, ``fast``).
    duration_s : float
        Duration, s.
    drives : tuple of Drive
        The driven inputs; the others stay at 0 V.
    sample_rate_hz : float, optional
        Sample rate, Hz; None: the rig's.
    """

    name: str
    kind: str
    duration_s: float
    drives: tuple[Drive, ...]
    sample_rate_hz: float | None = None  # None: the rig's

    def command(self, n_inputs: int, rig_rate_hz: float) -> tuple[FloatArray, FloatArray]:
        """Times (N,) s and commands (N, k) V.

        Parameters
        ----------
        n_inputs : int
            Number of inputs k of the rig.
        rig_rate_hz : float
            The rig's sample rate, Hz (used unless the spec has its own).

        Returns
        -------
        t : ndarray, shape (N,)
            Times from 0 to ``duration_s``, s.
        U : ndarray, shape (N, k)
            Commands, V.

        Raises
        ------
        InputError
            A drive of an unknown shape.
        """
        rate = self.sample_rate_hz or rig_rate_hz
        N = int(round(self.duration_s * rate)) + 1
        t = np.arange(N, dtype=np.float64) / rate
        U = np.zeros((N, n_inputs))
        for d in self.drives:
            U[:, d.input_index] = d(t)
        return t, U

    def describe(self, inputs: Sequence[str]) -> dict[str, object]:
        """The spec as JSON-serialisable data (an experiment's ``info`` in a recording).

        Parameters
        ----------
        inputs : sequence of str
            Names of the rig's inputs, indexed by :attr:`Drive.input_index`.

        Returns
        -------
        dict
            Suite version, duration, sample rate and the drives.
        """
        return {
            "suite_version": SUITE_VERSION,
            "duration_s": self.duration_s,
            "sample_rate_hz": self.sample_rate_hz,
            "drives": [
                {"input": inputs[d.input_index], "shape": d.shape, "amplitude_v": d.amplitude_v,
                 "frequency_hz": d.frequency_hz, "hold_s": d.hold_s, "ramp_v_per_s": d.ramp_v_per_s,
                 **({"phase_seed": d.phase_seed} if d.shape == "multisine" else {})}
                for d in self.drives
            ],
        }


def paper_suite(inputs: Sequence[str], *, amplitude_v: float = 200.0) -> tuple[ExperimentSpec, ...]:
    """The paper's protocol (Sec. VI-B-1, Fig. 8) plus ``multi_u``, for inputs ``inputs``.

    Parameters
    ----------
    inputs : sequence of str
        Names of the k inputs.
    amplitude_v : float
        Peak voltage of the major loops, V (minor loops: half; ``multi_u``:
        0.75 of it).

    Returns
    -------
    tuple of ExperimentSpec

    Raises
    ------
    InputError
        More than 12 inputs (the ``multi_u`` frequencies).
    """
    k = len(inputs)
    if k > len(MULTI_FREQUENCIES_HZ):
        raise InputError(f"the paper suite supports up to {len(MULTI_FREQUENCIES_HZ)} inputs")
    f, periods = 0.4, 3
    out: list[ExperimentSpec] = []
    for label, amp in (("major", amplitude_v), ("minor", amplitude_v / 2)):
        for j, name in enumerate(inputs):
            out.append(ExperimentSpec(f"{label}_{name}", label, periods / f, (Drive(j, "triangle", amp, f),)))
    if k >= 2:
        drives = tuple(Drive(j, "sine", 0.75 * amplitude_v, MULTI_FREQUENCIES_HZ[j]) for j in range(k))
        out.append(ExperimentSpec("multi_u", "multi", 10.0, drives))
    return tuple(out)


def standard_suite(inputs: Sequence[str], *, amplitude_v: float = 200.0) -> tuple[ExperimentSpec, ...]:
    """The paper's protocol plus the probes a diagnosis needs (suite version 1).

    Per input j, the others at 0 V: ``major_<j>`` and ``minor_<j>`` as in the
    paper suite; ``hold_<j>``: ramps at 400 V/s between plateaus 0, +0.75
    amplitude, -0.75 amplitude, 0 V (±150 V by default), each held 20 s,
    sampled at 1 kHz (creep, drift); ``fast10_<j>`` and ``fast40_<j>``:
    triangles ±amplitude at 10 Hz for 10 periods and at 40 Hz for 20 periods
    (dynamics); then ``multi_u``.

    Parameters
    ----------
    inputs : sequence of str
        Names of the k inputs.
    amplitude_v : float
        Peak voltage of the major loops, V.

    Returns
    -------
    tuple of ExperimentSpec

    Raises
    ------
    InputError
        More than 12 inputs (the ``multi_u`` frequencies).
    """
    base = paper_suite(inputs, amplitude_v=amplitude_v)
    majors = [s for s in base if s.kind in ("major", "minor")]
    extra: list[ExperimentSpec] = []
    hold_v = 0.75 * amplitude_v
    for j, name in enumerate(inputs):
        d = Drive(j, "plateaus", hold_v, hold_s=20.0, ramp_v_per_s=400.0)
        extra.append(ExperimentSpec(f"hold_{name}", "hold", plateau_duration(d.levels_v, 20.0, 400.0), (d,), 1000.0))
    for f, periods in ((10.0, 10), (40.0, 20)):
        for j, name in enumerate(inputs):
            extra.append(ExperimentSpec(f"fast{int(f)}_{name}", "fast", periods / f,
                                        (Drive(j, "triangle", amplitude_v, f),)))
    multi = [s for s in base if s.kind == "multi"]
    return tuple(majors + extra + multi)


def multisine_suite(inputs: Sequence[str], *, amplitude_v: float = 200.0) -> tuple[ExperimentSpec, ...]:
    """Every input at once, no one-input experiment: ``ms1``..``ms3``, random-phase multisines.

    Each record is 10 s (after the 0.5 s ramp from 0 V); input j of record r
    carries tones at 1..12 x 0.1 Hz (up to 1.2 Hz) with phases from seed
    ``100 r + j``, peak ``amplitude_v``.

    Parameters
    ----------
    inputs : sequence of str
        Names of the k inputs.
    amplitude_v : float
        Peak voltage of each multisine, V.

    Returns
    -------
    tuple of ExperimentSpec
    """
    out = []
    for r in range(1, 4):
        drives = tuple(Drive(j, "multisine", amplitude_v, 0.1, phase_seed=100 * r + j) for j in range(len(inputs)))
        out.append(ExperimentSpec(f"ms{r}", "multi", 10.0 + MULTISINE_RAMP_S, drives))
    return tuple(out)


def unipolar_suite(inputs: Sequence[str], *, amplitude_v: float = 200.0) -> tuple[ExperimentSpec, ...]:
    """Unipolar drive (0 to +amplitude only), as behind a unipolar amplifier.

    Per input j, the others at 0 V: ``uni_<j>`` (triangle 0 to
    ``amplitude_v``, 0.4 Hz, 3 periods) and ``uni_minor_<j>`` (0 to half of
    it); then ``multi_uni`` (k >= 2): every input at once,
    ``0.75 amplitude (1 - cos 2 pi f_j t) / 2`` with the ``multi_u`` frequencies, 10 s.

    Parameters
    ----------
    inputs : sequence of str
        Names of the k inputs.
    amplitude_v : float
        Maximum voltage of the major loops, V.

    Returns
    -------
    tuple of ExperimentSpec

    Raises
    ------
    InputError
        More than 12 inputs (the ``multi_u`` frequencies).
    """
    k = len(inputs)
    if k > len(MULTI_FREQUENCIES_HZ):
        raise InputError(f"the unipolar suite supports up to {len(MULTI_FREQUENCIES_HZ)} inputs")
    out: list[ExperimentSpec] = []
    for label, amp in (("uni", amplitude_v), ("uni_minor", amplitude_v / 2)):
        for j, name in enumerate(inputs):
            out.append(ExperimentSpec(f"{label}_{name}", "major" if label == "uni" else "minor", 3 / 0.4,
                                      (Drive(j, "unipolar_triangle", amp, 0.4),)))
    if k >= 2:
        drives = tuple(Drive(j, "unipolar_sine", 0.75 * amplitude_v, MULTI_FREQUENCIES_HZ[j]) for j in range(k))
        out.append(ExperimentSpec("multi_uni", "multi", 10.0, drives))
    return tuple(out)


SUITES = {"paper": paper_suite, "standard": standard_suite, "multisine": multisine_suite,
          "unipolar": unipolar_suite}


def get_suite(name: str, inputs: Sequence[str], *, amplitude_v: float = 200.0) -> tuple[ExperimentSpec, ...]:
    """The experiments of suite ``name`` for the given input names.

    Parameters
    ----------
    name : str
        A key of :data:`SUITES`: ``paper``, ``standard``, ``multisine`` or ``unipolar``.
    inputs : sequence of str
        Names of the k inputs.
    amplitude_v : float
        Peak voltage of the major loops, V.

    Returns
    -------
    tuple of ExperimentSpec

    Raises
    ------
    InputError
        An unknown suite, an amplitude that is not a positive voltage, or
        more inputs than the suite supports.
    """
    try:
        builder = SUITES[name]
    except KeyError:
        raise InputError(f"unknown suite {name!r} (known: {', '.join(sorted(SUITES))})") from None
    if not np.isfinite(amplitude_v) or amplitude_v <= 0:
        raise InputError("amplitude must be a positive voltage")
    return builder(inputs, amplitude_v=amplitude_v)
