"""blind: the diagnosis checked on scenarios whose effects are withheld.

Each trial draws a scenario (:mod:`mbwpipe.scenario`, campaign ``single``
or ``compound``), records the standard suite with the effects withheld,
identifies the classical model and diagnoses; only then is the sealed truth
read, by the scorer.  A trial is *exact* when the library effects the
diagnosis names (``verdict.effects``) are exactly the library effects
hidden; open-set effects (``play``, ``sensor``) must never get a known name,
so an open-set effect alone is exact with the verdict ``none`` or
``unexplained``.  The score (:func:`score`) counts, per library effect,
precision and recall; exact-set accuracy over all trials, over the
single-effect and over the compound ones; false alarms on scenarios with
no effect at all; open-set effects named as known ones, each proportion with its 95 % Wilson score
interval; and the held-out shrinkage per effect class on the axes that effect acts on.  Trials run in
parallel processes on the available cores, or on a Dask cluster (:mod:`mbwpipe._backend`); either way
the results are gathered in seed order, so the score does not depend on where they ran.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ._progress import Progress, finished
from .errors import InputError
from .formats.blind import BlindResult


def named_effects(verdict: dict[str, Any]) -> list[str]:
    """The library effects a verdict names (``none`` and ``unexplained`` are not effects).

    Parameters
    ----------
    verdict : dict
        A diagnosis verdict (``effect``, ``effects``).

    Returns
    -------
    list of str
        In the verdict's order.
    """
    from .scenario import LIBRARY

    return [e for e in verdict.get("effects", [verdict["effect"]]) if e in LIBRARY]


def run_trial(seed: int, suite: str = "standard", campaign: str = "single") -> dict[str, Any]:
    """One blind trial: the diagnoser sees only the recording; the truth is compared afterwards.

    Parameters
    ----------
    seed : int
        The scenario's seed, >= 0.
    suite : str, optional
        The protocol suite the scenario is recorded with.
    campaign : str, optional
        ``single`` or ``compound`` (:func:`mbwpipe.scenario.draw_campaign`).

    Returns
    -------
    dict
        ``seed``; ``truth`` (``effects``: type, variant, axes, magnitude of each); ``verdict`` (``effect``,
        ``effects``, ``axes``); ``exact`` (the library effects named are those hidden); and
        ``heldout_shrinkage``, per hidden effect type its mean held-out shrinkage over its axes (of the RMS), and
        ``heldout_excess_shrinkage``, the same of the RMS beyond the noise floor.
    """
    from .diagnose import diagnose
    from .identify import identify
    from .scenario import LIBRARY, draw_campaign, record

    sc = draw_campaign(seed, campaign)
    rec = record(sc, suite=suite)
    # --- the diagnosing side: recording only ---
    params = identify(rec).params
    gap = diagnose(rec, params).gap
    # --- the scoring side ---
    truth = sc.truth()
    verdict = gap.verdict
    hidden = {t for t in truth.types if t in LIBRARY}
    def on_axes(key: str) -> dict[str, float]:  # per hidden effect, the mean of a per-axis figure over its axes
        return {e["type"]: float(np.mean([gap.heldout[key][a] for a in e["axes"]])) for e in truth.effects}

    return {
        "seed": seed,
        "truth": {"effects": [dict(e) for e in truth.effects]},
        "verdict": {"effect": verdict["effect"], "effects": verdict["effects"], "axes": verdict["axes"]},
        "exact": set(named_effects(verdict)) == hidden,
        "heldout_shrinkage": on_axes("shrinkage"),
        "heldout_excess_shrinkage": on_axes("excess_shrinkage"),
    }


Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile: two-sided 95 % intervals


def _ratio(num: int, den: int) -> float | None:
    return num / den if den else None


def wilson_interval(k: int, n: int, *, z: float = Z95) -> list[float] | None:
    """The Wilson score interval of a proportion k/n (95 % by default).

    ``(p + z²/2n ± z sqrt(p(1-p)/n + z²/4n²)) / (1 + z²/n)`` with p = k/n (Wilson 1927): unlike
    p ± z sqrt(p(1-p)/n), it stays within [0, 1] and does not shrink to a point at k = 0 or k = n.

    Parameters
    ----------
    k : int
        Successes, 0 <= k <= n.
    n : int
        Trials, >= 0.
    z : float, optional
        The normal quantile of the confidence level (:data:`Z95`: 95 %).

    Returns
    -------
    list of float or None
        ``[low, high]``, fractions in [0, 1] (exactly 0 at k = 0, exactly 1 at k = n); None for n = 0.

    Raises
    ------
    InputError
        ``n`` < 0 or ``k`` outside [0, n].
    """
    if n < 0 or not 0 <= k <= n:
        raise InputError(f"a proportion needs 0 <= k <= n, got k = {k}, n = {n}")
    if n == 0:
        return None
    p = k / n
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z / (1 + z2 / n) * float(np.sqrt(p * (1 - p) / n + z2 / (4 * n * n)))
    low = 0.0 if k == 0 else max(0.0, centre - half)
    high = 1.0 if k == n else min(1.0, centre + half)
    return [low, high]


def _proportion(key: str, k: int, n: int) -> dict[str, Any]:
    """``key``: k/n (None for n = 0) and ``key_ci95``: its Wilson interval."""
    return {key: _ratio(k, n), f"{key}_ci95": wilson_interval(k, n)}


def score(trials: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Precision and recall per effect, exact-set accuracy, false alarms, open-set naming, shrinkage.

    Parameters
    ----------
    trials : sequence of dict
        Trials as :func:`run_trial` returns them.

    Returns
    -------
    dict
        ``trials``; ``exact_set`` (fraction of all trials), ``single_effect_exact`` and ``compound_exact``
        (over trials with one, and with two or more, library effects) with their counts; ``per_effect`` (per
        library effect: ``trials``, ``recall``, ``precision``); ``false_alarms_on_none`` (trials without any
        effect whose verdict is not ``none``) and ``n_none``; ``open_set_named_known`` (trials with an open-set
        effect where a library effect not hidden is named) and ``n_open_set``; beside each of these proportions
        and each ``recall`` and ``precision``, ``<name>_ci95``: its 95 % Wilson interval
        (:func:`wilson_interval`, None where nothing was counted); ``heldout_shrinkage`` (median,
        quartiles and values over hidden library effects, and the median per class) and
        ``heldout_excess_shrinkage`` (the same of the RMS beyond the noise floor); ``confusion`` (trials with
        at most one hidden effect: truth -> dominant verdict); ``smallest_detected`` per effect.
    """
    from .diagnose import VERDICTS
    from .scenario import LIBRARY, OPEN_SET

    n = len(trials)
    hidden = [[e["type"] for e in tr["truth"]["effects"]] for tr in trials]
    lib = [{t for t in h if t in LIBRARY} for h in hidden]
    named = [set(named_effects(tr["verdict"])) for tr in trials]
    per_effect = {}
    for e in LIBRARY:
        tp = sum(e in h and e in p for h, p in zip(lib, named))
        fn = sum(e in h and e not in p for h, p in zip(lib, named))
        fp = sum(e not in h and e in p for h, p in zip(lib, named))
        per_effect[e] = {"trials": tp + fn, **_proportion("recall", tp, tp + fn),
                         **_proportion("precision", tp, tp + fp), "false_named": fp}
    single = [tr for tr, h in zip(trials, lib) if len(h) == 1]
    compound = [tr for tr, h in zip(trials, lib) if len(h) >= 2]
    nones = [tr for tr, h in zip(trials, hidden) if not h]
    opens = [(tr, h, p) for tr, h, p, full in zip(trials, lib, named, hidden) if set(full) & set(OPEN_SET)]
    shrink = _shrinkage_summary(trials, "heldout_shrinkage")
    excess = _shrinkage_summary(trials, "heldout_excess_shrinkage")
    kinds = ("none", *LIBRARY, *OPEN_SET)
    confusion = {t: {v: 0 for v in VERDICTS} for t in kinds}
    for tr, h in zip(trials, hidden):
        if len(h) <= 1:
            confusion[h[0] if h else "none"][tr["verdict"]["effect"]] += 1
    smallest: dict[str, Any] = {}
    for tr, p in zip(trials, named):
        for e in tr["truth"]["effects"]:
            if e["type"] in p:
                (key, val), = e["magnitude"].items()
                size = float(np.max(np.abs(val))) if isinstance(val, list) else float(val)
                if e["type"] not in smallest or size < smallest[e["type"]]["value"]:
                    smallest[e["type"]] = {"key": key, "value": size, "variant": e["variant"], "seed": tr["seed"]}
    return {
        "trials": n,
        **_proportion("exact_set", sum(tr["exact"] for tr in trials), n),
        **_proportion("single_effect_exact", sum(tr["exact"] for tr in single), len(single)),
        "n_single_effect": len(single),
        **_proportion("compound_exact", sum(tr["exact"] for tr in compound), len(compound)),
        "n_compound": len(compound),
        "per_effect": per_effect,
        **_proportion("false_alarms_on_none", sum(tr["verdict"]["effect"] != "none" for tr in nones), len(nones)),
        "n_none": len(nones),
        **_proportion("open_set_named_known", sum(bool(p - h) for _, h, p in opens), len(opens)),
        "n_open_set": len(opens),
        "heldout_shrinkage": shrink,
        "heldout_excess_shrinkage": excess,
        "confusion": confusion,
        "smallest_detected": smallest,
    }


def _shrinkage_summary(trials: Sequence[dict[str, Any]], key: str) -> dict[str, Any]:
    """Median, quartiles, values and median per class of a per-trial shrinkage ``key`` over hidden library
    effects (trials without the key, read from an older file, are left out)."""
    from .scenario import LIBRARY

    per: dict[str, list[float]] = {e: [] for e in LIBRARY}
    for tr in trials:
        for e, v in tr.get(key, {}).items():
            if e in LIBRARY:
                per[e].append(float(v))
    values = [v for e in LIBRARY for v in per[e]]
    return {
        "median": float(np.median(values)) if values else None,
        "quartiles": [float(np.percentile(values, 25)), float(np.percentile(values, 75))] if values else None,
        "values": values,
        "median_per_effect": {e: float(np.median(v)) if v else None for e, v in per.items()},
    }


def _line(res: dict[str, Any]) -> str:
    truth = "+".join(e["type"] for e in res["truth"]["effects"]) or "none"
    named = "+".join(res["verdict"]["effects"])
    return f"trial {res['seed']}: {truth} -> {named}{'' if res['exact'] else '  (not exact)'}"


def blind(trials: int, *, start: int = 0, jobs: int = 0, suite: str = "standard", campaign: str = "compound",
          scheduler: str | None = None, progress: Progress | None = None) -> BlindResult:
    """Run ``trials`` blind trials with seeds start, start+1, ... on ``jobs`` processes (0: all cores) or a cluster.

    Parameters
    ----------
    trials : int
        Number of scenarios, >= 1.
    start : int, optional
        First seed, >= 0.
    jobs : int, optional
        Worker processes; 0 uses every core (ignored with ``scheduler``).
    suite : str, optional
        The protocol suite of every scenario.
    campaign : str, optional
        ``compound`` (0-3 effects in drawn forms, the default) or ``single`` (:mod:`mbwpipe.scenario`).
    scheduler : str, optional
        Address of a Dask scheduler (``tcp://HOST:8786``): the trials run on its workers
        (:func:`mbwpipe._backend.map_in_order`); None: local processes.  The score is the same either way.
    progress : Progress, optional
        Called with one line per finished trial (hidden effects -> named effects) and the trials done of all
        (:class:`mbwpipe._progress.Progress`).

    Returns
    -------
    BlindResult
        The score (:func:`score`) and every trial, in seed order.

    Raises
    ------
    InputError
        ``trials`` < 1, ``jobs`` < 0 or ``start`` < 0, an unknown suite or campaign, or a scheduler that
        cannot be reached (or ``distributed`` not installed).
    IdentificationError
        A scenario whose classical model cannot be identified.
    """
    from ._backend import map_in_order
    from .protocols import SUITES
    from .scenario import CAMPAIGNS

    if trials < 1 or jobs < 0 or start < 0:
        raise InputError(f"blind needs trials >= 1, jobs >= 0 and start >= 0, got {trials}, {jobs}, {start}")
    if campaign not in CAMPAIGNS:
        raise InputError(f"campaign must be one of {', '.join(CAMPAIGNS)}, got {campaign!r}")
    if suite not in SUITES:
        raise InputError(f"unknown suite {suite!r} (known: {', '.join(sorted(SUITES))})")
    seeds = list(range(start, start + trials))
    results = map_in_order(run_trial, [(s, suite, campaign) for s in seeds], jobs=jobs, scheduler=scheduler,
                           progress=finished(progress, trials, lambda _i, res: _line(res)))
    return BlindResult(suite=suite, campaign=campaign, seeds=(start, start + trials - 1), score=score(results),
                       trials=tuple(results))
