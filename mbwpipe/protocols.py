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

Every waveform starts at 0 V going up.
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
    """Symmetric triangle of peak ``amplitude`` starting at 0 going up."""
    phase = np.mod(np.asarray(t, dtype=np.float64) * frequency_hz, 1.0)
    return amplitude * np.where(phase < 0.25, 4 * phase, np.where(phase < 0.75, 2 - 4 * phase, 4 * phase - 4))


def sine(t: FloatArray, *, amplitude: float, frequency_hz: float) -> FloatArray:
    """``amplitude * sin(2 pi f t)``."""
    return amplitude * np.sin(2 * np.pi * frequency_hz * np.asarray(t, dtype=np.float64))


@dataclass(frozen=True)
class Drive:
    """The waveform on one input: ``shape`` is ``triangle`` or ``sine``."""

    input_index: int
    shape: str
    amplitude_v: float
    frequency_hz: float

    def __call__(self, t: FloatArray) -> FloatArray:
        if self.shape == "triangle":
            return triangle(t, amplitude=self.amplitude_v, frequency_hz=self.frequency_hz)
        if self.shape == "sine":
            return sine(t, amplitude=self.amplitude_v, frequency_hz=self.frequency_hz)
        raise InputError(f"unknown waveform shape {self.shape!r}")


@dataclass(frozen=True)
class ExperimentSpec:
    """One experiment of a suite."""

    name: str
    kind: str
    duration_s: float
    drives: tuple[Drive, ...]
    sample_rate_hz: float | None = None  # None: the rig's

    def command(self, n_inputs: int, rig_rate_hz: float) -> tuple[FloatArray, FloatArray]:
        """Times (N,) s and commands (N, k) V."""
        rate = self.sample_rate_hz or rig_rate_hz
        N = int(round(self.duration_s * rate)) + 1
        t = np.arange(N, dtype=np.float64) / rate
        U = np.zeros((N, n_inputs))
        for d in self.drives:
            U[:, d.input_index] = d(t)
        return t, U

    def describe(self, inputs: Sequence[str]) -> dict[str, object]:
        return {
            "suite_version": SUITE_VERSION,
            "duration_s": self.duration_s,
            "drives": [
                {"input": inputs[d.input_index], "shape": d.shape, "amplitude_v": d.amplitude_v,
                 "frequency_hz": d.frequency_hz}
                for d in self.drives
            ],
        }


def paper_suite(inputs: Sequence[str], *, amplitude_v: float = 200.0) -> tuple[ExperimentSpec, ...]:
    """The paper's protocol (Sec. VI-B-1, Fig. 8) plus ``multi_u``, for inputs ``inputs``."""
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


SUITES = {"paper": paper_suite}


def get_suite(name: str, inputs: Sequence[str], *, amplitude_v: float = 200.0) -> tuple[ExperimentSpec, ...]:
    """The experiments of suite ``name`` for the given input names."""
    try:
        builder = SUITES[name]
    except KeyError:
        raise InputError(f"unknown suite {name!r} (known: {', '.join(sorted(SUITES))})") from None
    if not np.isfinite(amplitude_v) or amplitude_v <= 0:
        raise InputError("amplitude must be a positive voltage")
    return builder(inputs, amplitude_v=amplitude_v)
