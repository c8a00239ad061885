"""diagnose: where the sim-to-real gap lies, which unmodelled effect causes it, how far it shrinks.

Given a recording and the identified classical model, in the files of this
package (one per step of the method):

1. *Where* (:mod:`.where`): the residual r = y - y_model per transfer (output i, excited
   input j) by segment class (rising, falling, the first ``POST_REVERSAL_S``
   after a turning point, holds, fast records, positive and negative
   voltage), by rate and by frequency band, against the noise floor.
   Classes come from the signals, never from experiment names.
2. *Which* (:mod:`.candidates`, :mod:`.selection`): each candidate of :data:`CANDIDATES` is a family of
   small physical augmentations in the forms of the literature, expressed by regressors that are the
   effects of :mod:`mbwpipe.effects` at unit magnitude: ``creep`` (free weights over first-order elements
   at 0.01 .. 1000 s, on the input path (D U)_i or on the output y_i), ``dynamics`` (one mode, or two
   modes and a first-order lag, profiled from 50 Hz to 0.4 x the sample rate), ``asymmetry`` (an even
   part of the input path or of the output, quadratic or cubic), ``drift`` (a ramp, a settling and a slow
   polynomial per record, a record-specific nuisance).  A variable-addition test: the residual is
   regressed on the candidates' regressors *together with* the sensitivities of the classical model to
   its own parameters (the Bouc-Wen parameters re-adjust), so no candidate is credited for what a
   retuned classical model absorbs.  Sets of forms are compared by leave-one-record-out error (every
   prediction made without its record); forward selection with backward re-testing finds any subset
   of the families (each entering and staying by a margin of ``ADD_FRACTION`` of the remaining excess);
   the gap is attributed among the found effects by Shapley values.  ``none`` when the residual is at
   the noise floor, ``unexplained`` when a structured residual remains that no candidate explains,
   ``insufficient excitation`` for a candidate the data cannot test.
3. *How far* (:mod:`.refit`, :mod:`.heldout`): the augmented model (the Bouc-Wen core and the chosen
   effects' parameters together) refitted by nonlinear least squares on the simulated residual of every
   record, from the linear fit; then the held-out RMS gap before (the classical model refitted without the
   record) and after (augmented, the effects chosen and the model refitted without the record), per axis
   and overall, and the shrinkage 1 - after/before.  With
   a single record, its later part (``SPLIT_FRACTION``) is held out, the
   simulation running through the earlier part so that the hysteresis state
   carries over.

Without an identified model (a device :func:`mbwpipe.identify.identify` refuses), :func:`linear_core`
gives the classical model ``y = D u`` by least squares, and the diagnosis says what the rest is.

Periodic multisines (:mod:`.periodic`): a recording whose every experiment is periodic with at least two
periods is diagnosed by :func:`.periodic.diagnose_periodic` instead: the candidate ``dynamics`` is then the
MIMO dynamic structure of :mod:`mbwpipe._dynfit` identified on some realisations and scored on the others,
and against a model with dynamics the diagnosis says what remains.

Unknown initial state (:mod:`.records`): the samples before the first turning point of each
record (the start-up segment, where a real rig's initial hysteresis state is
unknown) are left out of every fit and score.
"""


from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import _threads

from .._progress import Progress, counted
from .._effect_names import VERDICTS
from .._version import __version__
from ..errors import InputError
from ..formats.gap import Gap
from ..formats.params import ParamsFile
from ..formats.recording import Recording
from ..dynamics import DynamicModel
from ..model import BoucWenParams
from .candidates import CANDIDATES, N_COLUMN_FORMS, build
from .periodic import PeriodicOptions, diagnose_periodic, periodic_only
from .heldout import SPLIT_FRACTION, augmented, heldout, structure
from .records import linear_core, noise_floor, records
from .refit import Layout, Problem, better_start, budgets, modes_placed, refit_model, without_effects
from .selection import ADD_FLOOR, ADD_FRACTION, DRIFT, STRUCTURED, select
from .where import localise

__all__ = ["CANDIDATES", "VERDICTS", "Diagnosis", "PeriodicOptions", "augmented_params_file", "diagnose",
           "diagnose_periodic", "linear_core", "noise_floor", "periodic_only"]

CREEP_MIN_S = 30.0  # a record this long (or a hold) can show creep
ASYMMETRY_SWING = 0.2  # both polarities beyond this fraction of the range test asymmetry
DRIFT_MIN_S = 10.0  # this much recorded time can show drift
MIN_RECORD_S = 1.0  # a record where nothing moves is kept only when it lasts longer


@dataclass(frozen=True)
class Diagnosis:
    """The diagnosis (``gap``, format ``mbwpipe.gap``) and the augmented model with its effects.

    Parameters
    ----------
    gap : Gap
        What was found, where, and how far the gap shrinks.
    params : BoucWenParams
        The classical model re-adjusted together with the chosen effects.
    effects : tuple of dict
        The chosen effects as ``[[effects]]`` tables (:mod:`mbwpipe.effects`).
    dynamics : DynamicModel or None
        The dynamic model found on periodic multisines (its hysteresis is ``params``), or None.
    """

    gap: Gap
    params: BoucWenParams
    effects: tuple[dict[str, Any], ...] = field(default_factory=tuple)
    dynamics: DynamicModel | None = None


@_threads.one_blas_thread
def diagnose(rec: Recording, params: BoucWenParams, *, periodic: PeriodicOptions | None = None,
             progress: Progress | None = None) -> Diagnosis:
    """Diagnose the gap between ``rec`` and the classical model ``params`` (see the module docstring).

    A recording of periodic multisines only (:func:`periodic_only`) goes to :func:`diagnose_periodic`, with the
    options ``periodic``; every other recording takes the segment-class path.

    Parameters
    ----------
    rec : Recording
        The recording, simulated or ingested.
    params : BoucWenParams
        The identified classical model, with the recording's inputs and outputs.
    periodic : PeriodicOptions, optional
        The dynamic candidate's order, structures and budget on periodic multisines.
    progress : Progress, optional
        Called with a line of text at each step, and the steps done of all (the candidates' step counts one
        per candidate form, the last one per held-out record; :class:`mbwpipe._progress.Progress`).

    Returns
    -------
    Diagnosis

    Raises
    ------
    InputError
        Parameters for another device, or nothing to diagnose.
    """
    if (params.inputs, params.outputs) != (rec.inputs, rec.outputs):
        raise InputError(f"the parameters are for inputs {list(params.inputs)} / outputs {list(params.outputs)}, "
                         f"the recording has {list(rec.inputs)} / {list(rec.outputs)}")
    if periodic_only(rec):
        gap, dyn = diagnose_periodic(rec, DynamicModel.static(params), options=periodic,
                                     progress=None if progress is None else (lambda line: progress(line)))
        return Diagnosis(gap=gap, params=params if dyn is None else dyn.hysteresis, dynamics=dyn)
    if progress is not None:  # before the count is known: it depends on the records
        progress("classical model on every record")
    recs = [r for r in records(rec, params) if r.excited or r.t[-1] - r.t[0] > MIN_RECORD_S]
    if not recs:
        raise InputError("no record to diagnose: nothing moves and nothing lasts")
    sigma = noise_floor(recs)
    # held-out units: records, or the two parts of a single record
    units: list[tuple[int, np.ndarray]] = []
    split_note = None
    if len(recs) == 1:
        r = recs[0]
        cut = r.t[0] + (1 - SPLIT_FRACTION) * (r.t[-1] - r.t[0])
        units = [(0, r.keep & (r.t < cut)), (0, r.keep & (r.t >= cut))]
        split_note = (f"one record: its last {int(SPLIT_FRACTION * 100)} % is held out, the simulation running "
                      "through the earlier part so that the hysteresis state carries over")
    else:
        units = [(q, r.keep) for q, r in enumerate(recs)]
    # the steps: the classical model (done), where, which (then one per candidate form), the linear gap, the
    # refit, the held-out refits (then one per held-out unit)
    say = counted(progress, 5 + N_COLUMN_FORMS + len(units), start=1)
    say("where: residual by segment, rate and band")
    where = localise(recs, rec, sigma)
    excitation = {
        "creep": any(r.hold for r in recs) or any(r.t[-1] - r.t[0] >= CREEP_MIN_S for r in recs),
        "dynamics": any(r.fast for r in recs),
        "asymmetry": any(r.excited and np.min(r.U) < -ASYMMETRY_SWING * np.ptp(r.U)
                         and np.max(r.U) > ASYMMETRY_SWING * np.ptp(r.U) for r in recs),
        "drift": sum(r.t[-1] - r.t[0] for r in recs) >= DRIFT_MIN_S,
    }
    say("which: candidate effects, leave-one-record-out")
    design = build(recs, units, params, sigma, on_form=say)
    choice = select(design, units, excitation)
    say("how far: held-out gap before and after")
    verdict = dict(choice["verdict"])
    axes_idx = dict(verdict["effect_axes"])
    verdict["axes"] = [rec.outputs[i] for i in verdict["axes"]]
    verdict["effect_axes"] = {e: [rec.outputs[i] for i in ax] for e, ax in axes_idx.items()}
    chosen = list(choice["chosen"])
    lin_params, lin_effects = augmented(design, units, params, rec, chosen, axes_idx)
    problems = {d: Problem(recs, units, sigma, d, core=params) for d in (False, True)}
    problem = problems[DRIFT in chosen]
    everything = list(range(len(units)))
    linear = Layout(lin_params if chosen else params, lin_effects, problem.rate_hz)
    starts = [linear, Layout(params, without_effects(linear.tables), problem.rate_hz)]
    # where the modes are, a structure the linear fit does not settle: on the whole output (the modes last, as
    # the mechanics would filter the whole strain) or on the hysteresis core only (the modes first, creep and
    # asymmetry added after them); the same parameters, so the better start decides
    core_only = modes_placed(linear.tables, first=True)
    if core_only != linear.tables:
        starts.append(Layout(linear.params, core_only, problem.rate_hz))
    layout, (start_cost, *_) = better_start(problem, everything, starts)
    say("how far: the augmented model refitted by nonlinear least squares")
    full_evals, fold_evals = budgets(problem.entries(everything), layout.size, problem.work)
    full = refit_model(problem, layout, everything, max_nfev=full_evals if chosen else 1)
    say("how far: held-out gap before and after, both models refitted without each record")
    held = heldout(design, units, recs, rec, params, chosen, axes_idx, full, structure(layout), problems,
                   split_note, sigma, fold_evals=fold_evals, on_fold=say)
    aug_params = full.params if chosen else params
    effects = [*full.tables, *(e for e in lin_effects if e["type"] == "drift")]
    gap = Gap(
        inputs=tuple(rec.inputs), outputs=tuple(rec.outputs), verdict=verdict, candidates=choice["candidates"],
        attribution=choice["attribution"], where=where, heldout=held,
        method={
            "test": "variable addition with the classical model's parameter sensitivities, leave-one-record-out",
            "selection": "forward selection with backward re-testing", "add_fraction": ADD_FRACTION,
            "add_floor_power_over_noise": ADD_FLOOR, "structured_excess": STRUCTURED,
            "start_up": "samples before the first turning point are left out", "steps": choice["steps"],
        },
        augmented={"effects": list(effects),
                   "note": "the Bouc-Wen parameters and the chosen effects' parameters refitted together by "
                           "nonlinear least squares (Levenberg-Marquardt on the simulated residual, from the "
                           "linearised fit, or from the classical model when that is closer) on every record",
                   "refit": {"chi2_linear_start": start_cost,
                             "start": "linear" if layout is linear else (
                                 "classical" if layout is starts[1] else "linear, the modes on the core only"),
                             "modes": ("on the core only (creep and asymmetry after them)"
                                       if any(t["type"] == "dynamics" for t in layout.tables)
                                       and layout.tables == modes_placed(layout.tables, first=True)
                                       and layout.tables != modes_placed(layout.tables, first=False)
                                       else "on the whole output"),
                             "chi2": 2 * full.result.cost,
                             "samples": int(full.result.fun.size), "evaluations": full.result.nfev,
                             "jacobians": full.result.njev, "converged": bool(full.result.converged),
                             "message": full.result.message}},
    )
    return Diagnosis(gap=gap, params=aug_params, effects=tuple(effects))


def augmented_params_file(result: Diagnosis, *, classical: str, recording: str) -> ParamsFile:
    """The augmented model of a diagnosis as a parameter file (format ``mbwpipe.params``).

    Drift is a property of a record, not of the device: it is not carried into the model.

    Parameters
    ----------
    result : Diagnosis
        The diagnosis.
    classical, recording : str
        Names of the classical parameter file and of the recording, for the provenance.

    Returns
    -------
    ParamsFile
        The re-adjusted Bouc-Wen parameters with the chosen effects.
    """
    return ParamsFile(result.params, fit={}, identifiability={},
                      provenance={"stage": "diagnose", "mbwpipe_version": __version__,
                                  "classical": classical, "recording": recording},
                      effects=tuple(e for e in result.effects if e["type"] != "drift"), dynamics=result.dynamics)
