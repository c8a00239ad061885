"""predict: the model's outputs for a recording's inputs, and how far they are from the measured ones.

Each experiment is simulated with :func:`mbwpipe.dynamics.simulate_dynamic` from one of three starts:

- at rest (the default): zero state, the hysteresis depoled;
- ``periodic``: the experiment is one period of a periodic input, and the prediction is the periodic
  steady state (:func:`mbwpipe.dynamics.periodic_state`);
- ``initial_samples = N``: the state (the linear dynamics' states and the hysteresis state) estimated
  from the first N measured samples (:func:`mbwpipe.dynamics.estimate_state`), from rest or, with
  ``periodic``, refined from the periodic state.  Nothing else of the measured output is used.

The error of a prediction is the RMS, per output, of measured minus predicted over the samples after the
first N (all samples without ``initial_samples``), µm: the figure of the fine steering mirror benchmark
(one period of a realisation, the first 100 samples for the state) when the experiments are its periods.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ._version import __version__
from .dynamics import PREDICT_PERIODS as PERIODS, DynamicModel, predict_outputs
from .errors import InputError
from .formats.recording import Experiment, Recording

#: Largest relative difference between a recording's sample interval and a dynamic model's sample time.
SAMPLE_TIME_RTOL = 1e-6
#: Largest relative spread of a recording's sample intervals around their mean for a dynamic model (times
#: rounded in a lab file pass; a gap or a second rate does not).
UNIFORM_RTOL = 1e-3
#: The fraction of its start that the slowest pole may keep after the periods that
#: :func:`mbwpipe.dynamics.periodic_state` simulates at most (``PERIODS``): a shorter period is refused, its
#: periodic state would not settle.
SETTLED = 1e-9


@dataclass(frozen=True)
class ExperimentError:
    """The error of one experiment's prediction.

    Parameters
    ----------
    experiment : str
        The experiment's name.
    first_sample : int
        The first sample scored (from 0): the number of initial samples, 0 without them.
    rms_um : tuple of float
        RMS of measured minus predicted output over the samples from ``first_sample`` on, µm, per output in
        the recording's order.
    mean_um : tuple of float
        The mean of measured minus predicted output over the same samples, µm: a sensor offset the model
        does not hold shows here.
    """

    experiment: str
    first_sample: int
    rms_um: tuple[float, ...]
    mean_um: tuple[float, ...]


@dataclass(frozen=True)
class PredictResult:
    """A prediction: the predicted recording and its errors against the measured one.

    Parameters
    ----------
    recording : Recording
        The recording's experiments (names, time bases, inputs) with the predicted outputs, µm;
        ``source = "model"``.
    errors : tuple of ExperimentError
        Per experiment, in the recording's order.
    """

    recording: Recording
    errors: tuple[ExperimentError, ...]

    @property
    def mean_rms_um(self) -> tuple[float, ...]:
        """Per output, the experiments' RMS errors averaged over the experiments, µm (the benchmark's mean)."""
        return tuple(float(v) for v in np.mean([e.rms_um for e in self.errors], axis=0))

    @property
    def mean_error_um(self) -> tuple[float, ...]:
        """Per output, the experiments' mean errors averaged over the experiments, µm."""
        return tuple(float(v) for v in np.mean([e.mean_um for e in self.errors], axis=0))

    @property
    def overall_rms_um(self) -> float:
        """:attr:`mean_rms_um` averaged over the outputs, µm (the benchmark's figure)."""
        return float(np.mean(self.mean_rms_um))


def _order(have: tuple[str, ...], want: tuple[str, ...], what: str) -> list[int]:
    """The columns of ``have`` in the order of ``want``, or a refusal when the names differ."""
    if sorted(have) != sorted(want):
        raise InputError(f"the recording's {what} {list(have)} are not the model's {list(want)}")
    return [have.index(name) for name in want]


def _check_time(e: Experiment, model: DynamicModel) -> None:
    ts = model.sample_time_s
    dt = np.diff(e.t)
    mean = e.duration_s / (e.n_samples - 1)
    if abs(mean - ts) > SAMPLE_TIME_RTOL * ts:
        raise InputError(f"experiment {e.name}: sample interval {mean:.9g} s ({1 / mean:.6g} Hz), the model's "
                         f"sample time {ts:.9g} s ({1 / ts:.6g} Hz): resample the recording or use a model of its rate")
    worst = float(np.max(np.abs(dt - mean)))
    if worst > UNIFORM_RTOL * mean:
        q = int(np.argmax(np.abs(dt - mean))) + 1
        raise InputError(f"experiment {e.name}: non-uniform sampling (the interval before sample {q} is "
                         f"{dt[q - 1]:.9g} s, the mean {mean:.9g} s); a dynamic model needs uniform samples")


def _check_period(e: Experiment, model: DynamicModel) -> None:
    if model.order == 0:
        return
    radius = float(np.max(np.abs(model.poles)))
    if radius > 0 and PERIODS * e.n_samples * math.log(radius) > math.log(SETTLED):
        need = math.ceil(math.log(SETTLED) / (PERIODS * math.log(radius)))
        raise InputError(f"experiment {e.name}: {e.n_samples} samples are too short a period for a periodic "
                         f"prediction: the slowest pole (modulus {radius:.6g}) needs periods of at least {need} "
                         f"samples to settle within {PERIODS} periods")


def check(recording: Recording, model: DynamicModel, *, initial_samples: int | None = None,
          periodic: bool = False) -> None:
    """Refuse what :func:`predict` cannot predict, before any work.

    Parameters
    ----------
    recording : Recording
        The recording.
    model : DynamicModel
        The model.
    initial_samples : int, optional
        As for :func:`predict`.
    periodic : bool, optional
        As for :func:`predict`.

    Raises
    ------
    InputError
        Input or output names other than the model's; for a dynamic model a sample interval more than
        :data:`SAMPLE_TIME_RTOL` (relative) from its sample time or non-uniform sampling; ``initial_samples``
        below 1 or not below an experiment's length (no sample would be left to score); with ``periodic``, an
        experiment too short a period for the periodic state to settle.
    """
    _order(recording.inputs, model.inputs, "inputs")
    _order(recording.outputs, model.outputs, "outputs")
    if initial_samples is not None and initial_samples < 1:
        raise InputError(f"the initial samples must be at least 1, got {initial_samples}")
    for e in recording.experiments:
        if initial_samples is not None and initial_samples >= e.n_samples:
            raise InputError(f"experiment {e.name}: {e.n_samples} samples; the first {initial_samples} for the "
                             "initial state leave none to predict")
        if model.order:
            _check_time(e, model)
        if periodic:
            _check_period(e, model)


def predict(recording: Recording, model: DynamicModel, *, initial_samples: int | None = None,
            periodic: bool = False) -> PredictResult:
    """The model's outputs for the recording's inputs, and their RMS error against the measured outputs.

    Parameters
    ----------
    recording : Recording
        The inputs (V) to predict for and the measured outputs (µm) to score against; its inputs and outputs
        are the model's by name, in any order.
    model : DynamicModel
        The model (order 0 for a static one, which takes any sample rate).
    initial_samples : int, optional
        Estimate each experiment's initial state (linear states and hysteresis state) from its first
        ``initial_samples`` measured outputs, and score the samples after them.
    periodic : bool, optional
        Take each experiment as one period of a periodic input and predict its periodic steady state
        (refined from the first samples with ``initial_samples``).

    Returns
    -------
    PredictResult
        The predicted recording (``source = "model"``, the recording's names, time bases, inputs and order;
        provenance: the stage, the model's structure and order, the options) and the errors.

    Raises
    ------
    InputError
        As for :func:`check`, or a simulation that diverges.

    Examples
    --------
    >>> import numpy as np
    >>> from mbwpipe import BoucWenParams
    >>> from mbwpipe.dynamics import DynamicModel
    >>> from mbwpipe.formats.recording import Experiment, Recording
    >>> from mbwpipe.predict import predict
    >>> p = BoucWenParams(D=[[0.17]], A=[[0.06]], B=[[0.007]], Gamma=[[0.0016]])
    >>> t = np.arange(101) / 100.0
    >>> U = 200.0 * np.sin(2 * np.pi * t)[:, None]
    >>> rec = Recording(("u1",), ("y1",), (Experiment("sine", t, U, 0.17 * U),))
    >>> res = predict(rec, DynamicModel.static(p))
    >>> res.recording.source, len(res.errors[0].rms_um)
    ('model', 1)
    """
    check(recording, model, initial_samples=initial_samples, periodic=periodic)
    ji = _order(recording.inputs, model.inputs, "inputs")
    jo = _order(recording.outputs, model.outputs, "outputs")
    back = [model.outputs.index(name) for name in recording.outputs]  # model's output order -> the recording's
    first = initial_samples or 0
    experiments, errors = [], []
    for e in recording.experiments:
        U = np.ascontiguousarray(e.U[:, ji])
        Y = predict_outputs(model, U, e.Y[:, jo], initial_samples=initial_samples, periodic=periodic)[:, back]
        err = e.Y[first:] - Y[first:]
        rms, mean = np.sqrt(np.mean(err**2, axis=0)), np.mean(err, axis=0)
        experiments.append(dataclasses.replace(e, Y=Y))  # the same experiment, every field but Y kept
        errors.append(ExperimentError(e.name, first, tuple(float(v) for v in rms), tuple(float(v) for v in mean)))
    provenance = {"stage": "predict", "mbwpipe_version": __version__,
                  "model": {"structure": model.structure, "order": model.order},
                  "initial_samples": initial_samples, "periodic": periodic, "recording_source": recording.source}
    rec = Recording(recording.inputs, recording.outputs, tuple(experiments), source="model", seed=None,
                    provenance=provenance)
    return PredictResult(recording=rec, errors=tuple(errors))
