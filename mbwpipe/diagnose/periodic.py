"""The diagnosis of periodic multisine recordings: the MIMO dynamic structures as the candidate ``dynamics``,
and what remains of a model's held-out residual.

A recording whose every experiment is a periodic multisine of at least two periods (``period_samples`` > 0,
the experiments :func:`mbwpipe._dynfit.periodic_experiments` gives, their transient first periods dropped), with
realisations enough to hold some out (:func:`periodic_only`), is diagnosed here rather than by the segment-class path of :func:`mbwpipe.diagnose.diagnose`: that path's
``dynamics`` candidate has one or two modes per output, where a device with coupled modes and non-collocated
outputs needs the full MIMO dynamic structures of :mod:`mbwpipe._dynfit`, and its classes (holds, reversals,
single-input records) say little about multisines.

1. Fit and held-out records: in each level (inputs' RMS), the first half of its groups of realisations fit,
   the others are held out (:func:`mbwpipe._dynfit.split_validation`).
2. Every held-out record is predicted from the model's periodic steady state over one period of its input
   (nothing of the record is used but that, and a constant offset per record and output, a sensor's zero, as
   the held-out figures of the segment path fit), and compared with each of its steady periods.
3. Against a static model: the candidate ``dynamics`` is the dynamic structure identified on the fit records
   only (:func:`mbwpipe._dynfit.identify_dynamic`, with the order, structures and time budget of
   :class:`PeriodicOptions`); it enters by the selection's margins (:mod:`.selection`: it removes at least
   ``ADD_FRACTION`` of the static model's held-out excess power and ``ADD_FLOOR`` noise powers), and its axes
   by the same rule.  Against a dynamic model: no candidate; the remainder is described.
4. The remainder (the held-out residual of the model kept), per output and level: its RMS and share of the
   output's variance, its periodic part's power at the excited and at the non-excited bins against the noise
   power from the period-to-period differences (power at the non-excited bins, beside a well-fitted linear part,
   is nonlinear distortion the model misses), and its growth with the level.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .. import _dynfit as df
from ..dynamics import DynamicModel
from ..errors import IdentificationError, InputError
from ..formats.gap import Gap
from ..formats.recording import Recording
from .selection import ADD_FLOOR, ADD_FRACTION, AXIS_GAIN, AXIS_SHARE, STRUCTURED

FloatArray = NDArray[np.float64]

#: The dynamic candidate's defaults: a small order (the benchmark's mirror wants identify's larger ones: give
#: ``order``), the cheaper structure, a time budget (s).
ORDER = 8
STRUCTURES = ("cascade",)
MAX_SECONDS = 120.0
#: The smallest noise RMS taken, µm (a noise-free simulated device has none), as :func:`.records.noise_floor`.
NOISE_MIN_UM = 1e-6
#: A periodic input is a multisine when this many DFT bins of its period hold this share of the largest bin's
#: power (a sine has one, a triangle two: 1/9 squared of its fundamental at the third harmonic).
MULTISINE_BINS = 10
MULTISINE_SHARE = 1e-2
#: A DFT bin is excited when the inputs' power there exceeds this share of the largest bin's.
EXCITED_SHARE = 1e-8


@dataclass(frozen=True)
class PeriodicOptions:
    """How the dynamic candidate is identified on periodic multisines.

    Parameters
    ----------
    order : int or None
        The linear order (None: identify's rule, which without validation records takes its default order).
    structures : tuple of str
        ``cascade`` and/or ``feedback``.
    max_seconds : float
        Wall-clock budget of the identification, s: it stops at its best point then, and the gap says so.
    """

    order: int | None = ORDER
    structures: tuple[str, ...] = STRUCTURES
    max_seconds: float = MAX_SECONDS

    def __post_init__(self) -> None:
        if self.order is not None and self.order < 1:
            raise InputError(f"the dynamic candidate's order must be at least 1, got {self.order}")
        if not self.structures or any(s not in df.STRUCTURES for s in self.structures):
            raise InputError(f"structures must be among {list(df.STRUCTURES)}, got {list(self.structures)}")
        if not self.max_seconds > 0:
            raise InputError(f"the time budget must be positive, got {self.max_seconds} s")


def periodic_only(rec: Recording) -> bool:
    """Whether ``rec`` takes the periodic path: every experiment a periodic multisine of at least two periods
    (:data:`MULTISINE_BINS` bins or more excited in a period), and realisations enough to hold some out.

    A periodic sine or triangle (ingest detects their periods) is no multisine: it takes the segment path.

    Parameters
    ----------
    rec : Recording

    Returns
    -------
    bool
    """
    if not rec.experiments or not all(e.period_samples and len(e.t) // e.period_samples >= 2
                                      for e in rec.experiments):
        return False
    records = df.periodic_experiments(rec.experiments)
    if not all(_multisine(r) for r in records):
        return False
    return bool(df.split_validation(df.group_levels(records), rec.n_inputs)[1])


def _multisine(record: df.Periodic) -> bool:
    """At least :data:`MULTISINE_BINS` bins of the input's period hold :data:`MULTISINE_SHARE` of its largest
    bin's power."""
    p = np.sum(np.abs(np.fft.rfft(record.steady_input, axis=0)[1:]) ** 2, axis=1)
    return bool(p.size) and int(np.sum(p >= MULTISINE_SHARE * p.max())) >= MULTISINE_BINS


def residuals(model: DynamicModel, record: df.Periodic) -> FloatArray:
    """The held-out residual of one record: measured minus the model's periodic steady state, each period,
    less one constant offset per output.

    Parameters
    ----------
    model : DynamicModel
    record : Periodic

    Returns
    -------
    ndarray, shape (P, N, n)
        µm.
    """
    R = record.Y - df.steady_output(model, record)[None]
    return R - R.mean(axis=(0, 1), keepdims=True)


def _noise_power(records: Sequence[df.Periodic]) -> FloatArray:
    """Per output, the noise variance of one sample from the period-to-period differences, µm²."""
    v = [np.mean(np.var(r.Y, axis=0, ddof=1), axis=0) for r in records]
    return np.maximum(np.mean(v, axis=0), NOISE_MIN_UM ** 2)


def _excited(record: df.Periodic) -> NDArray[np.bool_]:
    """The excited bins 1 .. N/2 of the record's input (summed over inputs)."""
    p = np.sum(np.abs(np.fft.rfft(record.steady_input, axis=0)[1:]) ** 2, axis=1)
    return p > EXCITED_SHARE * p.max()


def remainder(R: Sequence[FloatArray], records: Sequence[df.Periodic], outputs: Sequence[str],
              noise: FloatArray) -> dict[str, Any]:
    """What a model leaves on held-out records, per output and level (see the module docstring, step 4).

    Parameters
    ----------
    R : sequence of ndarray, shape (P, N, n)
        :func:`residuals` of each record, µm.
    records : sequence of Periodic
    outputs : sequence of str
    noise : ndarray, shape (n,)
        Noise variance of one sample, µm².

    Returns
    -------
    dict
        ``levels``: per level (``"<RMS> V"``), per output ``rms_um``, ``variance_share``, ``excited_power_um2``,
        ``non_excited_power_um2`` (the periodic part's variance at those bins), ``non_excited_share`` (of the
        two: the distortion's share of the periodic residual), ``excited_over_noise`` and
        ``non_excited_over_noise`` (mean power per bin over the noise's per bin in the period average);
        ``level_exponent`` per output (the slope of log RMS over log level: 1 for a linear misfit, more for
        missed distortion; None with one level); ``structured`` per output (a power per bin of more than
        twice the noise's at the excited or non-excited bins).
    """
    groups = df.group_levels(list(records))
    index = {id(r): q for q, r in enumerate(records)}
    levels: dict[str, Any] = {}
    lv, rms_lv = [], []
    for g in groups:
        Rg = [R[index[id(r)]] for r in g]
        ss = sum(np.sum(x ** 2, axis=(0, 1)) for x in Rg)
        count = sum(x.shape[0] * x.shape[1] for x in Rg)
        var = np.mean([np.var(r.Y, axis=(0, 1)) for r in g], axis=0)
        exc = np.zeros(len(outputs))
        non = np.zeros(len(outputs))
        exc_b = non_b = noise_b = 0.0
        for x, r in zip(Rg, g):
            P, N = x.shape[:2]
            X = np.abs(np.fft.rfft(x.mean(axis=0), axis=0)[1:]) ** 2 * 2 / N ** 2  # variance per bin
            mask = _excited(r)
            exc += X[mask].sum(axis=0)
            non += X[~mask].sum(axis=0)
            exc_b += mask.sum()
            non_b += (~mask).sum()
            noise_b += 1.0 / P
        noise_bin = noise * (noise_b / len(Rg)) * 2 / Rg[0].shape[1]  # the noise's variance per bin, mean over P
        rms = np.sqrt(ss / count)
        key = f"{g[0].level:.4g} V"
        lv.append(g[0].level)
        rms_lv.append(rms)
        e_over = exc / max(exc_b, 1) / noise_bin
        n_over = non / max(non_b, 1) / noise_bin if non_b else np.full(len(outputs), np.nan)
        levels[key] = {o: {"rms_um": float(rms[i]),
                           "variance_share": float(rms[i] ** 2 / var[i]) if var[i] > 0 else None,
                           "excited_power_um2": float(exc[i] / len(Rg)),
                           "non_excited_power_um2": float(non[i] / len(Rg)),
                           "non_excited_share": float(non[i] / (exc[i] + non[i])) if exc[i] + non[i] > 0 else None,
                           "excited_over_noise": float(e_over[i]),
                           "non_excited_over_noise": None if not non_b else float(n_over[i])}
                       for i, o in enumerate(outputs)}
    if len(lv) >= 2:
        x = np.log(lv)
        slopes = [float(np.polyfit(x, np.log(np.maximum([r[i] for r in rms_lv], 1e-300)), 1)[0])
                  for i in range(len(outputs))]
        exponent: dict[str, float | None] = dict(zip(outputs, slopes))
    else:
        exponent = {o: None for o in outputs}
    structured = {o: any(c[o]["excited_over_noise"] > 2 or (c[o]["non_excited_over_noise"] or 0) > 2
                         for c in levels.values()) for o in outputs}
    return {"levels": levels, "level_exponent": exponent, "structured": structured,
            "note": "the held-out residual after one offset per record and output; powers of its period "
                    "average per DFT bin against the noise's (from the period-to-period differences)"}


def _figures(R: Sequence[FloatArray], records: Sequence[df.Periodic], noise: FloatArray) -> tuple[FloatArray, ...]:
    """Per output: RMS over every held-out period and sample, µm; the output's range, µm; power over noise."""
    ss = sum(np.sum(x ** 2, axis=(0, 1)) for x in R)
    count = sum(x.shape[0] * x.shape[1] for x in R)
    rms = np.sqrt(ss / count)
    rng = np.ptp(np.concatenate([r.Y.reshape(-1, r.Y.shape[2]) for r in records]), axis=0)
    return rms, rng, rms ** 2 / noise


def _shrink(after: float, before: float) -> float:
    return float(1 - after / before) if before > 0 else 0.0


def diagnose_periodic(rec: Recording, model: DynamicModel, *, options: PeriodicOptions | None = None,
                      progress: Callable[[str], None] | None = None) -> tuple[Gap, DynamicModel | None]:
    """Diagnose a periodic multisine recording against ``model`` (static: with the dynamic candidate; dynamic:
    what remains).

    Parameters
    ----------
    rec : Recording
        Every experiment a periodic multisine of at least two periods.
    model : DynamicModel
        The model diagnosed (order 0: static, the candidate ``dynamics`` is tried).
    options : PeriodicOptions, optional
    progress : callable, optional
        Receives a line per step (and the dynamic identification's own lines).

    Returns
    -------
    Gap, DynamicModel or None
        The diagnosis; the dynamic model identified when ``dynamics`` is named, else None.

    Raises
    ------
    InputError
        A recording without periodic experiments of two periods or more, or too few realisations to hold some
        out.
    """
    opts = options or PeriodicOptions()
    say = progress or (lambda _line: None)
    if (tuple(model.inputs), tuple(model.outputs)) != (tuple(rec.inputs), tuple(rec.outputs)):
        raise InputError(f"the model is for inputs {list(model.inputs)} / outputs {list(model.outputs)}, the "
                         f"recording has {list(rec.inputs)} / {list(rec.outputs)}")
    if not (rec.experiments and all(e.period_samples and len(e.t) // e.period_samples >= 2
                                    for e in rec.experiments)) \
            or not all(_multisine(r) for r in df.periodic_experiments(rec.experiments)):
        raise InputError("a model with dynamics is diagnosed on periodic multisines only: every experiment "
                         "a multisine of at least two periods (ingest --period N, or characterize --suite "
                         "orthogonal_multisine)")
    records = df.periodic_experiments(rec.experiments)
    fit, held = df.split_validation(df.group_levels(records), rec.n_inputs)
    if not held:
        raise InputError(f"no record to hold out: each level needs at least two groups of {rec.n_inputs} "
                         "realisations (the orthogonal_multisine suite has them)")
    fs = df.sample_rate_hz(rec.experiments)
    noise = _noise_power(held)
    sigma = np.sqrt(noise)
    outs = list(rec.outputs)
    static = model.order == 0
    label = "static" if static else f"{model.structure} (order {model.order})"
    say(f"periodic multisines: {len(fit)} fit and {len(held)} held-out records; the {label} model's periodic "
        "steady state on the held-out ones")
    R0 = [residuals(model, r) for r in held]
    rms0, rng, pow0 = _figures(R0, held, noise)
    excess0 = np.maximum(pow0 - 1, 0)
    E0 = float(np.mean(excess0))
    candidates: dict[str, Any] = {
        e: {"status": "not tested on periodic multisines"} for e in ("creep", "asymmetry", "drift")}
    dyn_info: dict[str, Any] = {}
    chosen: DynamicModel | None = None
    R1, rms1, pow1 = R0, rms0, pow0
    if static:
        t0 = time.monotonic()
        say(f"dynamics: the {' and '.join(opts.structures)} structure(s) of order "
            f"{opts.order if opts.order is not None else 'chosen'} identified on the fit records "
            f"(budget {opts.max_seconds:g} s; a large device takes minutes)")
        try:
            dfit = df.identify_dynamic(fit, inputs=rec.inputs, outputs=rec.outputs, fs_hz=fs,
                                       structures=opts.structures, order=opts.order,
                                       deadline=t0 + opts.max_seconds, progress=lambda line: say(f"  {line}"))
        except (IdentificationError, InputError) as exc:
            candidates["dynamics"] = {"status": f"not identified ({exc})"}
            dfit = None
        if dfit is not None:
            seconds = time.monotonic() - t0
            say("dynamics: the identified structure on the held-out records")
            Rd = [residuals(dfit.model, r) for r in held]
            rmsd, _, powd = _figures(Rd, held, noise)
            gain = pow0 - powd
            mean_gain = float(np.mean(gain))
            enters = mean_gain >= max(ADD_FRACTION * E0, ADD_FLOOR) and E0 >= 0.2 * STRUCTURED
            form = f"{dfit.structure}, order {dfit.order}"
            candidates["dynamics"] = {"status": "found" if enters else "not significant", "best_form": form,
                                      "explained_fraction": float(mean_gain / E0) if E0 > 0 else 0.0,
                                      **({"chosen_form": form} if enters else {})}
            short = dfit.stopped_short or (f"the time budget ({opts.max_seconds:g} s) was reached"
                                           if seconds >= opts.max_seconds else None)
            dyn_info = {"structure": dfit.structure, "order": dfit.order, "seconds": round(seconds, 1),
                        "stopped_short": short,
                        "heldout_rms_um": dict(zip(outs, map(float, rmsd)))}
            if enters:
                chosen, R1, rms1, pow1 = dfit.model, Rd, rmsd, powd
    else:
        candidates["dynamics"] = {"status": "in the model given"}
    excess1 = np.maximum(pow1 - 1, 0)
    E1 = float(np.mean(excess1))
    gain = excess0 - excess1
    axes = [i for i in range(len(outs)) if gain[i] >= AXIS_GAIN and gain[i] >= AXIS_SHARE * excess0[i]]
    named = chosen is not None
    effect = "dynamics" if named else ("none" if E1 < STRUCTURED else "unexplained")
    verdict = {"effect": effect, "effects": ["dynamics"] if named else [],
               "forms": {"dynamics": candidates["dynamics"]["chosen_form"]} if named else {},
               "effect_axes": {"dynamics": [outs[i] for i in axes]} if named else {},
               "axes": [outs[i] for i in axes] if named else [],
               "classical_cv_power_over_noise": float(np.mean(pow0)),
               "remaining_excess_power_over_noise": E1, "structured_remainder": E1 >= STRUCTURED}
    share = float((E0 - E1) / E0) if named and E0 > 0 else 0.0
    attribution = {"classical_excess_power_over_noise": E0, "shares": {"dynamics": share} if named else {},
                   "remaining_share": 1 - share if E0 > 0 else 0.0,
                   "method": "one candidate on periodic multisines: its drop of the held-out excess power"}
    ex0, ex1 = np.sqrt(excess0 * noise), np.sqrt(excess1 * noise)
    heldout = {
        "records": [r.name for r in held],
        "rms_before_um": dict(zip(outs, map(float, rms0))), "rms_after_um": dict(zip(outs, map(float, rms1))),
        "rms_before_pct": {o: float(100 * v / g) if g > 0 else 0.0 for o, v, g in zip(outs, rms0, rng)},
        "rms_after_pct": {o: float(100 * v / g) if g > 0 else 0.0 for o, v, g in zip(outs, rms1, rng)},
        "shrinkage": {o: _shrink(a, b) for o, a, b in zip(outs, rms1, rms0)},
        "noise_floor_um": dict(zip(outs, map(float, sigma))),
        "excess_before_um": dict(zip(outs, map(float, ex0))), "excess_after_um": dict(zip(outs, map(float, ex1))),
        "excess_shrinkage": {o: _shrink(a, b) for o, a, b in zip(outs, ex1, ex0)},
        "overall": {"rms_before_um": float(np.sqrt(np.mean(rms0 ** 2))),
                    "rms_after_um": float(np.sqrt(np.mean(rms1 ** 2))),
                    "shrinkage": _shrink(float(np.sqrt(np.mean(rms1 ** 2))), float(np.sqrt(np.mean(rms0 ** 2)))),
                    "excess_shrinkage": _shrink(float(np.sqrt(np.mean(ex1 ** 2))), float(np.sqrt(np.mean(ex0 ** 2))))},
        "note": ("periodic multisines: each held-out record predicted from the model's periodic steady state (one "
                 "offset per record and output fitted on it); before: the " + label + " model as given" +
                 ("; after: with the dynamic structure identified on the fit records only" if static else
                  "; no candidate is tried against a dynamic model")),
    }
    say("remainder: the held-out residual by output and level")
    rem = remainder(R1, held, outs, noise)
    periodic = {
        "path": "every experiment is a periodic multisine: the MIMO dynamic structures as the candidate dynamics, "
                "scored on held-out realisations (the segment-class path is not run)",
        "model": label, "fit_records": [r.name for r in fit], "heldout_records": [r.name for r in held],
        "sample_rate_hz": fs, "dynamics": dyn_info or None, "remainder": rem,
    }
    gap = Gap(inputs=tuple(rec.inputs), outputs=tuple(rec.outputs), verdict=verdict, candidates=candidates,
              attribution=attribution, where={"noise_floor_um": dict(zip(outs, map(float, sigma)))},
              heldout=heldout,
              method={"test": "held-out realisations of periodic multisines", "add_fraction": ADD_FRACTION,
                      "add_floor_power_over_noise": ADD_FLOOR, "structured_excess": STRUCTURED,
                      "dynamic_candidate": {"order": opts.order, "structures": list(opts.structures),
                                            "max_seconds": opts.max_seconds}},
              augmented={"effects": [], "note": "the dynamic structure identified on the fit records"
                         if chosen is not None else "no effect added"},
              periodic=periodic)
    return gap, chosen
