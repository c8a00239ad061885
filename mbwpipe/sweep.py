"""sweep: how far one parameter file's compensator carries over a batch of devices.

The question a manufacturer asks before trusting one identified parameter file for every tube of a
batch: the classical compensator (Eq. 17-18) is built once, from the *unperturbed* parameters, and
applied to N plants whose cores differ from them.  Each plant's D, A, B and Gamma are those of the file
with every entry multiplied by its own factor ``1 + spread * u``, u uniform on [-1, 1] (``spread`` 0.1:
±10 %), drawn from ``numpy.random.default_rng(seed)`` in the order plant 0, 1, ... and within a plant
D, A, B, Gamma row by row; the draws are made before any plant runs, so they do not depend on where the
plants run (:mod:`mbwpipe._backend`: local processes or a Dask cluster).

Each plant is driven with the ``triangles`` references (one axis at a time, Table I's "after" runs;
their amplitudes from the unperturbed model) through :func:`mbwpipe.compensate.run_log`, and its
figures are those :func:`mbwpipe.evaluate.evaluate` gives the run: h/H of each direct transfer and
H_cpl/H of each coupling, in %.  The plant's surroundings (amplifier limits, sensor, effects, sample
rate, noise seed) are a rig's, the same for every plant, or by default the bare model: 250 V limits,
10 kHz, no noise and no effects (then the unperturbed plant is the compensator's model, and its
figures are the compensator's own residue, near 0).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from ._progress import Progress, finished
from .errors import InputError
from .formats.rig import DEFAULT_LIMIT_V, DEFAULT_SAMPLE_RATE_HZ, RigConfig, bare_rig
from .formats.sweep import GROUPS, SweepResult
from .model import BoucWenParams

DISTRIBUTION = "uniform"
REFERENCE = "triangles"
COMPENSATOR = "bouc-wen"
MODEL_RIG = "model"  # the name of the bare plant (no rig given)


def perturbed(params: BoucWenParams, rng: np.random.Generator, spread: float) -> BoucWenParams:
    """``params`` with each entry of D, A, B and Gamma times ``1 + spread * u``, u uniform on [-1, 1].

    Parameters
    ----------
    params : BoucWenParams
        The nominal model (D, A in µm/V; B, Gamma in 1/V).
    rng : numpy.random.Generator
        The source of the factors, drawn for D, A, B, Gamma in that order (n x k each).
    spread : float
        Relative half-width of the factors, in [0, 1).

    Returns
    -------
    BoucWenParams
        The perturbed model, with the same names (``spread`` 0: the same entries).
    """
    mats = {name: getattr(params, name) * (1.0 + spread * rng.uniform(-1.0, 1.0, params.shape))
            for name in ("D", "A", "B", "Gamma")}
    return params.replace(**mats)


def model_rig(params: BoucWenParams) -> RigConfig:
    """The bare plant of a model: its core alone, 250 V limits, 10 kHz, no noise, no effects.

    Parameters
    ----------
    params : BoucWenParams
        The core.

    Returns
    -------
    RigConfig
        Named :data:`MODEL_RIG`, seed 0.
    """
    return bare_rig(params, name=MODEL_RIG, sample_rate_hz=DEFAULT_SAMPLE_RATE_HZ, limit_v=DEFAULT_LIMIT_V,
                    description="the bare model: no noise, no effects")


def plant_figures(nominal: BoucWenParams, core: BoucWenParams, rig: RigConfig) -> dict[str, Any]:
    """Table I's "after" ratios of the compensator of ``nominal`` on the plant of core ``core``.

    Parameters
    ----------
    nominal : BoucWenParams
        The model the compensator and the references are built from.
    core : BoucWenParams
        The plant's hysteresis core (the same names as ``nominal``).
    rig : RigConfig
        The plant's surroundings; its own model is replaced by ``core``.

    Returns
    -------
    dict
        ``hysteresis`` (per output: h/H in %) and ``coupling`` (per ``OUT<-IN``: H_cpl/H in %), None where
        a ratio cannot be formed.
    """
    from .compensate import CompensateOptions, run_log
    from .evaluate import evaluate
    from .references import builtin

    refs = builtin(REFERENCE, nominal, rate_hz=rig.sample_rate_hz)
    plant = dataclasses.replace(rig, params=core)
    run = run_log(nominal, refs, plant, CompensateOptions(compensator=COMPENSATOR, limit_v=tuple(rig.limit_v)),
                  baseline=None)
    after = (evaluate([("plant", run)]).after or {}).get(COMPENSATOR, {})
    return {g: {k: v["ratio_pct"] for k, v in after.get(g, {}).items()} for g in GROUPS}


def summarize(nominal: dict[str, Any], per_plant: list[dict[str, Any]]) -> dict[str, Any]:
    """Per transfer: the nominal figure, median, 5th and 95th percentiles, extremes over the plants.

    Parameters
    ----------
    nominal : dict
        The unperturbed plant's figures (:func:`plant_figures`), %.
    per_plant : list of dict
        Each perturbed plant's figures, %.

    Returns
    -------
    dict
        Per group and transfer: ``nominal``, ``median``, ``p5``, ``p95``, ``min``, ``max`` (%, None without
        any value) and ``n``, the plants whose ratio could be formed.
    """
    out: dict[str, Any] = {}
    for g in GROUPS:
        out[g] = {}
        for key, nom in nominal[g].items():
            vals = np.array([p[g][key] for p in per_plant if p[g].get(key) is not None], dtype=float)
            q = [float(x) for x in np.percentile(vals, [50, 5, 95])] if vals.size else [None] * 3
            out[g][key] = {"nominal": nom, "median": q[0], "p5": q[1], "p95": q[2],
                           "min": float(vals.min()) if vals.size else None,
                           "max": float(vals.max()) if vals.size else None, "n": int(vals.size)}
    return out


def _line(i: int, fig: dict[str, Any]) -> str:
    name = "nominal plant" if i == 0 else f"plant {i}"
    return f"{name}: h/H " + ", ".join(f"{k} {'-' if v is None else f'{v:.2f}'} %"
                                       for k, v in fig["hysteresis"].items())


def sweep(params: BoucWenParams, *, plants: int, spread: float, seed: int, rig: RigConfig | None = None,
          jobs: int = 0, scheduler: str | None = None, provenance: dict[str, Any] | None = None,
          progress: Progress | None = None) -> SweepResult:
    """The compensator of ``params`` on ``plants`` plants perturbed around them (see the module docstring).

    Parameters
    ----------
    params : BoucWenParams
        The identified model: the compensator's, and the centre of the perturbations.
    plants : int
        Number of perturbed plants, >= 1.
    spread : float
        Relative half-width of each entry's uniform perturbation, in [0, 1) (0.1: ±10 %).
    seed : int
        Seed of the perturbations, >= 0.
    rig : RigConfig, optional
        The plants' surroundings (limits, sensor, effects, sample rate, noise seed), with the model's names;
        default the bare model (:func:`model_rig`).
    jobs : int, optional
        Local processes, >= 0 (0: every core); ignored with ``scheduler``.
    scheduler : str, optional
        Address of a Dask scheduler (``tcp://HOST:8786``); None: local processes.
    provenance : dict, optional
        Stored in the result (the parameter file's name and hash).
    progress : Progress, optional
        Called with one line per finished plant (the unperturbed one first) and the plants done of all
        (:class:`mbwpipe._progress.Progress`).

    Returns
    -------
    SweepResult
        The unperturbed plant's figures, their summary over the plants, and each plant's.

    Raises
    ------
    InputError
        ``plants`` < 1, a spread outside [0, 1), a negative seed or ``jobs``, a rig whose names differ from
        the model's, a rig with a dynamic model (each plant's core replaces a static one), or a scheduler that
        cannot be reached.
    """
    from ._backend import map_in_order

    if plants < 1:
        raise InputError(f"sweep needs plants >= 1, got {plants}")
    if not (0.0 <= spread < 1.0):
        raise InputError(f"spread must be in [0, 1) (a relative half-width: 0.1 is ±10 %), got {spread}")
    if seed < 0 or jobs < 0:
        raise InputError(f"seed and jobs must be >= 0, got {seed}, {jobs}")
    base = model_rig(params) if rig is None else rig
    if base.model is not None:
        raise InputError(f"rig {base.name} has a dynamic model; sweep puts each plant's static core in a static "
                         "rig's place and takes no dynamic one")
    if (base.inputs, base.outputs) != (params.inputs, params.outputs):
        raise InputError(f"rig {base.name} has inputs {list(base.inputs)} / outputs {list(base.outputs)}, the "
                         f"parameters {list(params.inputs)} / {list(params.outputs)}")
    rng = np.random.default_rng(seed)
    cores = [params] + [perturbed(params, rng, spread) for _ in range(plants)]
    figures = map_in_order(plant_figures, [(params, c, base) for c in cores], jobs=jobs, scheduler=scheduler,
                           progress=finished(progress, len(cores), _line))
    nominal, per_plant = figures[0], figures[1:]
    return SweepResult(provenance=dict(provenance or {}), rig=base.name, compensator=COMPENSATOR,
                       reference=REFERENCE, plants=plants, spread=float(spread), distribution=DISTRIBUTION,
                       seed=int(seed), nominal=nominal, summary=summarize(nominal, per_plant),
                       per_plant=tuple(per_plant))
