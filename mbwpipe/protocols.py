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
put it, reached by a 0.5 s ramp from 0 V), except the periodic ones.

``orthogonal_multisine`` (:func:`orthogonal_multisine_suite`) is for
identifying linear dynamics: periodic orthogonal random-phase multisines on
every input at once (Pintelon and Schoukens, System Identification, a
frequency domain approach, 2nd ed., 2012, sec. 3.7; :func:`orthogonal_multisines`),
P periods of N samples back to back, each record starting where its period
starts (no ramp: a step from rest at the first sample).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .errors import InputError
from .formats.rig import DEFAULT_SAMPLE_RATE_HZ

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


def multisine_bins(*, f_min_hz: float, f_max_hz: float, sample_rate_hz: float,
                   period_samples: int) -> tuple[int, int]:
    """The first and last DFT bins of a period of ``period_samples`` samples between ``f_min_hz`` and ``f_max_hz``.

    Parameters
    ----------
    f_min_hz, f_max_hz : float
        The band, Hz; the bins are those ``l`` with ``f_min_hz <= l fs / N <= f_max_hz``, above DC and below
        the Nyquist frequency.
    sample_rate_hz : float
        The sample rate fs, Hz.
    period_samples : int
        Samples a period, N.

    Returns
    -------
    tuple of int
        ``(first, last)``, inclusive.

    Raises
    ------
    InputError
        Fewer than 4 samples a period, a non-positive rate, or no bin in the band.
    """
    if int(period_samples) != period_samples or period_samples < 4:
        raise InputError(f"a period needs at least 4 samples, got {period_samples}")
    if not (np.isfinite(sample_rate_hz) and sample_rate_hz > 0):
        raise InputError(f"the sample rate must be positive, got {sample_rate_hz} Hz")
    df = sample_rate_hz / period_samples
    lo = max(1, int(np.ceil(f_min_hz / df - 1e-9)))
    hi = min((int(period_samples) - 1) // 2, int(np.floor(f_max_hz / df + 1e-9)))
    if not (np.isfinite(f_min_hz) and np.isfinite(f_max_hz)) or hi < lo:
        raise InputError(f"no DFT bin between {f_min_hz:g} and {f_max_hz:g} Hz (bins of {df:g} Hz at "
                         f"{sample_rate_hz:g} Hz, {period_samples} samples a period, below Nyquist)")
    return lo, hi


def orthogonal_multisine_period(n_inputs: int, *, period_samples: int, bins: tuple[int, int], rms_v: float,
                                realisation: int, seed: int) -> FloatArray:
    """One period (N, k) in V of realisation ``realisation`` of :func:`orthogonal_multisines`.

    Realisations ``g k .. g k + k - 1`` form group ``g``; in it, input j of realisation ``g k + s`` has at bin
    ``l`` the DFT ``c exp(i (phi_glj + 2 pi j s / k))``: random phases ``phi`` (uniform, drawn from
    ``numpy.random.default_rng([seed, g])``, one per bin and input) times the DFT matrix ``exp(2 pi i j s / k)``,
    so that the k x k input matrix of a group at every excited bin is ``diag(exp(i phi)) T`` with T unitary
    up to sqrt(k): condition number 1.  ``c`` is the same at every excited bin and input (a flat amplitude
    spectrum), 0 elsewhere, set so that each input's RMS is ``rms_v``.

    Parameters
    ----------
    n_inputs : int
        Number of inputs k.
    period_samples : int
        Samples a period, N.
    bins : tuple of int
        First and last excited DFT bin, inclusive (:func:`multisine_bins`).
    rms_v : float
        RMS of each input, V.
    realisation : int
        Index of the realisation, >= 0.
    seed : int
        Seed of the phases, >= 0.

    Returns
    -------
    ndarray, shape (N, k)
        The period, V.
    """
    k, N = int(n_inputs), int(period_samples)
    lo, hi = bins
    group, s = divmod(int(realisation), k)
    phases = np.random.default_rng([int(seed), group]).uniform(0.0, 2 * np.pi, (hi - lo + 1, k))
    tone_v = rms_v * np.sqrt(2.0 / (hi - lo + 1))  # each tone's amplitude: the RMS of F tones is tone_v sqrt(F / 2)
    X = np.zeros((N // 2 + 1, k), dtype=np.complex128)
    X[lo:hi + 1] = (tone_v * N / 2) * np.exp(1j * (phases + 2 * np.pi * np.arange(k) * s / k))
    return np.fft.irfft(X, n=N, axis=0)


def orthogonal_multisines(n_inputs: int, *, sample_rate_hz: float, f_min_hz: float, f_max_hz: float, rms_v: float,
                          realisations: int, period_samples: int = 4096, n_periods: int = 2,
                          seed: int = 0) -> FloatArray:
    """Periodic orthogonal random-phase multisines for k inputs (Pintelon and Schoukens 2012, sec. 3.7).

    Every excited bin from ``f_min_hz`` to ``f_max_hz`` carries the same amplitude on every input;
    per group of k realisations the inputs' phases are made orthogonal by the DFT matrix
    (:func:`orthogonal_multisine_period`), so that the frequency-response matrix ``G = Y U^-1`` of each group
    is as well conditioned as it can be.  Each realisation is ``n_periods`` periods of ``period_samples``
    samples back to back, exactly periodic.

    Parameters
    ----------
    n_inputs : int
        Number of inputs k, >= 1.
    sample_rate_hz : float
        Sample rate fs, Hz.
    f_min_hz, f_max_hz : float
        The excited band, Hz (bins ``l fs / N`` within it, above DC, below Nyquist).
    rms_v : float
        RMS of each input, V, > 0.
    realisations : int
        Number of realisations R, a positive multiple of k.
    period_samples : int, optional
        Samples a period N, >= 4.
    n_periods : int, optional
        Periods P of each realisation, >= 1.
    seed : int, optional
        Seed of the phases, >= 0: the same seed gives the same signals.

    Returns
    -------
    ndarray, shape (P N, k, R)
        The inputs, V: time on axis 0, then input, then realisation.

    Raises
    ------
    InputError
        A band with no bin, R not a positive multiple of k, a non-positive RMS or period count, a negative seed.

    Examples
    --------
    >>> from mbwpipe.protocols import orthogonal_multisines
    >>> U = orthogonal_multisines(3, sample_rate_hz=1e4, f_min_hz=1.0, f_max_hz=2e3, rms_v=20.0,
    ...                           realisations=3, period_samples=1024)
    >>> U.shape, round(float(U[:, 0, 0].std()), 6)
    ((2048, 3, 3), 20.0)
    """
    bins = _check_orthogonal(n_inputs, sample_rate_hz=sample_rate_hz, f_min_hz=f_min_hz, f_max_hz=f_max_hz,
                             rms_v=rms_v, realisations=realisations, period_samples=period_samples,
                             n_periods=n_periods, seed=seed)
    return np.stack([np.tile(orthogonal_multisine_period(n_inputs, period_samples=period_samples, bins=bins,
                                                         rms_v=rms_v, realisation=r, seed=seed), (n_periods, 1))
                     for r in range(realisations)], axis=2)


def _check_orthogonal(n_inputs: int, *, sample_rate_hz: float, f_min_hz: float, f_max_hz: float, rms_v: float,
                      realisations: int, period_samples: int, n_periods: int, seed: int) -> tuple[int, int]:
    if int(n_inputs) != n_inputs or n_inputs < 1:
        raise InputError(f"need at least one input, got {n_inputs}")
    if int(realisations) != realisations or realisations < 1 or realisations % n_inputs:
        raise InputError(f"the realisations ({realisations}) must be a positive multiple of the inputs ({n_inputs})")
    if int(n_periods) != n_periods or n_periods < 1:
        raise InputError(f"need at least one period, got {n_periods}")
    if not (np.isfinite(rms_v) and rms_v > 0):
        raise InputError(f"the RMS level must be a positive voltage, got {rms_v}")
    if int(seed) != seed or seed < 0:
        raise InputError(f"the seed must be a whole number >= 0, got {seed}")
    return multisine_bins(f_min_hz=f_min_hz, f_max_hz=f_max_hz, sample_rate_hz=sample_rate_hz,
                          period_samples=period_samples)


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
    ``unipolar_sine``, ``multisine`` or ``orthogonal_multisine``.  For
    ``plateaus`` the levels are ``0, +amplitude, -amplitude, 0`` V, each held
    ``hold_s``, with ramps of ``ramp_v_per_s`` between them; a ``multisine``
    draws its phases from ``phase_seed``; an ``orthogonal_multisine`` is the
    input ``input_index`` of realisation ``realisation`` of
    :func:`orthogonal_multisine_period` (``amplitude_v`` its RMS,
    ``frequency_hz`` the period's inverse, ``period_samples`` samples a
    period, ``bins``, ``group_size`` inputs, seed ``phase_seed``), sampled at
    ``frequency_hz * period_samples`` Hz.  Calling a drive on times ``t``
    (N,) s gives its waveform (N,) V.

    Parameters
    ----------
    input_index : int
        Index of the driven input.
    shape : str
        The waveform, one of the above.
    amplitude_v : float
        Peak (unipolar shapes: maximum; ``orthogonal_multisine``: RMS) voltage, V.
    frequency_hz : float
        Frequency of the periodic shapes and base frequency of a multisine, Hz.
    hold_s : float
        Hold time of each plateau, s (``plateaus``).
    ramp_v_per_s : float
        Slope of the ramps between plateaus, V/s (``plateaus``).
    phase_seed : int
        Seed of a multisine's phases.
    period_samples : int
        Samples a period of an ``orthogonal_multisine``.
    bins : tuple of int
        First and last excited DFT bin of an ``orthogonal_multisine``, inclusive.
    realisation : int
        The realisation of an ``orthogonal_multisine``.
    group_size : int
        Inputs k of an ``orthogonal_multisine`` (realisations per group).
    """

    input_index: int
    shape: str
    amplitude_v: float
    frequency_hz: float = 0.0
    hold_s: float = 0.0
    ramp_v_per_s: float = 0.0
    phase_seed: int = 0
    period_samples: int = 0
    bins: tuple[int, int] = (0, 0)
    realisation: int = 0
    group_size: int = 1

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
        if self.shape == "orthogonal_multisine":
            period = orthogonal_multisine_period(self.group_size, period_samples=self.period_samples, bins=self.bins,
                                                 rms_v=self.amplitude_v, realisation=self.realisation,
                                                 seed=self.phase_seed)[:, self.input_index]
            q = np.rint(np.asarray(t, dtype=np.float64) * (self.frequency_hz * self.period_samples)).astype(np.int64)
            return period[q % self.period_samples]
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
    period_samples : int, optional
        Samples a period of a periodic experiment (its commands repeat exactly every ``period_samples``
        samples); 0: not periodic.
    """

    name: str
    kind: str
    duration_s: float
    drives: tuple[Drive, ...]
    sample_rate_hz: float | None = None  # None: the rig's
    period_samples: int = 0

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
            Suite version, duration, sample rate and the drives; for a periodic experiment also
            ``n_periods`` (its period is the experiment's ``period_samples`` in the recording).
        """
        periodic = {"n_periods": int(round(self.duration_s * (self.sample_rate_hz or 0.0) + 1)) // self.period_samples
                    } if self.period_samples else {}
        return {
            "suite_version": SUITE_VERSION,
            "duration_s": self.duration_s,
            "sample_rate_hz": self.sample_rate_hz,
            **periodic,
            "drives": [
                {"input": inputs[d.input_index], "shape": d.shape, "amplitude_v": d.amplitude_v,
                 "frequency_hz": d.frequency_hz, "hold_s": d.hold_s, "ramp_v_per_s": d.ramp_v_per_s,
                 **({"phase_seed": d.phase_seed} if d.shape in ("multisine", "orthogonal_multisine") else {}),
                 **({"period_samples": d.period_samples, "bins": list(d.bins), "realisation": d.realisation}
                    if d.shape == "orthogonal_multisine" else {})}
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


#: The ``orthogonal_multisine`` suite: RMS levels as fractions of the amplitude, realisations per input, samples a
#: period, periods, the band as fractions of the sample rate (from one bin up), and the seed of the phases.
ORTHOGONAL_LEVELS = (0.05, 0.1, 0.2)
ORTHOGONAL_GROUPS = 2
ORTHOGONAL_PERIOD_SAMPLES = 4096
ORTHOGONAL_PERIODS = 3  # the first a transient from rest (the hysteresis leaves its virgin curve): identify drops it
ORTHOGONAL_F_MAX = 0.2
ORTHOGONAL_SEED = 2012


def level_name(rms_v: float) -> str:
    """An RMS level in an experiment's name: ``20`` for 20 V, ``2p5`` for 2.5 V.

    Parameters
    ----------
    rms_v : float
        The level, V.

    Returns
    -------
    str
    """
    return f"{rms_v:g}".replace(".", "p").replace("-", "m")


def orthogonal_multisine_suite(inputs: Sequence[str], *, amplitude_v: float = 200.0,
                               sample_rate_hz: float = DEFAULT_SAMPLE_RATE_HZ) -> tuple[ExperimentSpec, ...]:
    """Periodic orthogonal random-phase multisines on every input at once, at three levels.

    Per level (RMS :data:`ORTHOGONAL_LEVELS` times ``amplitude_v``: 10, 20 and 40 V at 200 V) and realisation
    i = 1 .. R (R = :data:`ORTHOGONAL_GROUPS` k), ``ms_<level>_r<i>``: realisation i - 1 of
    :func:`orthogonal_multisines` (every bin from fs / N to ``ORTHOGONAL_F_MAX`` fs, N =
    :data:`ORTHOGONAL_PERIOD_SAMPLES` samples a period, :data:`ORTHOGONAL_PERIODS` periods back to back, seed
    :data:`ORTHOGONAL_SEED`: the same phases at every level), at the rig's rate fs.

    Parameters
    ----------
    inputs : sequence of str
        Names of the k inputs.
    amplitude_v : float
        Sets the RMS levels, V.
    sample_rate_hz : float
        The rig's sample rate fs, Hz (the experiments are at it).

    Returns
    -------
    tuple of ExperimentSpec
        Kind ``periodic``, ``period_samples`` N.
    """
    k, N, P = len(inputs), ORTHOGONAL_PERIOD_SAMPLES, ORTHOGONAL_PERIODS
    bins = multisine_bins(f_min_hz=sample_rate_hz / N, f_max_hz=ORTHOGONAL_F_MAX * sample_rate_hz,
                          sample_rate_hz=sample_rate_hz, period_samples=N)
    out = []
    for fraction in ORTHOGONAL_LEVELS:
        rms = fraction * amplitude_v
        for r in range(ORTHOGONAL_GROUPS * k):
            drives = tuple(Drive(j, "orthogonal_multisine", rms, sample_rate_hz / N, phase_seed=ORTHOGONAL_SEED,
                                 period_samples=N, bins=bins, realisation=r, group_size=k) for j in range(k))
            out.append(ExperimentSpec(f"ms_{level_name(rms)}_r{r + 1}", "periodic", (P * N - 1) / sample_rate_hz,
                                      drives, sample_rate_hz, period_samples=N))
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
          "orthogonal_multisine": orthogonal_multisine_suite, "unipolar": unipolar_suite}


def get_suite(name: str, inputs: Sequence[str], *, amplitude_v: float = 200.0,
              sample_rate_hz: float = DEFAULT_SAMPLE_RATE_HZ) -> tuple[ExperimentSpec, ...]:
    """The experiments of suite ``name`` for the given input names.

    Parameters
    ----------
    name : str
        A key of :data:`SUITES`: ``paper``, ``standard``, ``multisine``, ``orthogonal_multisine`` or
        ``unipolar``.
    inputs : sequence of str
        Names of the k inputs.
    amplitude_v : float
        Peak voltage of the major loops, V (``orthogonal_multisine``: sets the RMS levels).
    sample_rate_hz : float
        The rig's sample rate, Hz: read by ``orthogonal_multisine`` only (its experiments are defined in samples
        at that rate).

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
    if builder is orthogonal_multisine_suite:
        return orthogonal_multisine_suite(inputs, amplitude_v=amplitude_v, sample_rate_hz=sample_rate_hz)
    return builder(inputs, amplitude_v=amplitude_v)
