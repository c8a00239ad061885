"""blind: the diagnosis checked on scenarios whose effect is withheld.

Each trial draws a scenario (:mod:`mbwpipe.scenario`), records the standard
suite with the effect withheld, identifies the classical model and
diagnoses; only then is the sealed truth read, by the scorer.  Right
verdicts: the effect's name for a library effect, ``none`` for no effect,
``unexplained`` for the open-set effect (``play``).  Trials run in parallel
processes on the available cores.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

from .errors import InputError
from .formats.blind import BlindResult


def expected_verdict(effect: str) -> str:
    """The right verdict for a scenario's true effect: ``unexplained`` for an open-set effect, else the effect.

    Parameters
    ----------
    effect : str
        The truth's effect: ``none``, a library effect or an open-set one (``play``).

    Returns
    -------
    str
        The verdict a right diagnosis gives.
    """
    from .scenario import OPEN_SET

    return "unexplained" if effect in OPEN_SET else effect


def run_trial(seed: int, suite: str = "standard") -> dict[str, Any]:
    """One blind trial: the diagnoser sees only the recording; the truth is compared afterwards.

    Parameters
    ----------
    seed : int
        The scenario's seed (:func:`mbwpipe.scenario.draw`), >= 0.
    suite : str, optional
        The protocol suite the scenario is recorded with.

    Returns
    -------
    dict
        ``seed``; ``truth`` (``effect``, ``axes``, ``magnitude``); ``verdict``
        (``effect``, ``effects``, ``axes``); ``right`` (the verdict's effect
        is :func:`expected_verdict` of the truth's); and
        ``heldout_shrinkage_truth_axes``, the mean held-out shrinkage over
        the truth's axes (None when it has none).

    Raises
    ------
    InputError
        A negative seed or an unknown suite.
    IdentificationError
        The classical model cannot be identified from the recording.
    """
    from .diagnose import diagnose
    from .identify import identify
    from .scenario import draw, record

    sc = draw(seed)
    rec = record(sc, suite=suite)
    # --- the diagnosing side: recording only ---
    params = identify(rec).params
    gap = diagnose(rec, params).gap
    # --- the scoring side ---
    truth = sc.truth()
    verdict = gap.verdict
    axes = list(truth.axes)
    shrink = [gap.heldout["shrinkage"][a] for a in axes] if axes else []
    return {
        "seed": seed,
        "truth": {"effect": truth.effect, "axes": axes, "magnitude": truth.magnitude},
        "verdict": {"effect": verdict["effect"], "effects": verdict["effects"], "axes": verdict["axes"]},
        "right": verdict["effect"] == expected_verdict(truth.effect),
        "heldout_shrinkage_truth_axes": float(np.mean(shrink)) if shrink else None,
    }


def score(trials: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Confusion matrix, accuracy, false alarms on none, shrinkage, smallest effects detected.

    Parameters
    ----------
    trials : sequence of dict
        Trials as :func:`run_trial` returns them.

    Returns
    -------
    dict
        ``trials`` (their number); ``accuracy`` (share right); ``false_alarms_on_none``
        (share of the ``none`` scenarios with another verdict) and ``n_none``;
        ``per_effect`` (trials and right ones per true effect); ``confusion``
        (true effect -> verdict -> count); ``heldout_shrinkage`` (median,
        quartiles and values over the trials of a library effect); and
        ``smallest_detected`` (per effect diagnosed right at least once, the
        smallest magnitude so diagnosed: key, value, seed).  The shares are None
        when there is nothing to divide by.
    """
    from .diagnose import VERDICTS
    from .scenario import CHOICES

    confusion = {t: {v: 0 for v in VERDICTS} for t in CHOICES}
    for tr in trials:
        confusion[tr["truth"]["effect"]][tr["verdict"]["effect"]] += 1
    n = len(trials)
    right = sum(tr["right"] for tr in trials)
    nones = [tr for tr in trials if tr["truth"]["effect"] == "none"]
    alarms = sum(tr["verdict"]["effect"] != "none" for tr in nones)
    real = [tr["heldout_shrinkage_truth_axes"] for tr in trials
            if tr["truth"]["effect"] not in ("none", "play") and tr["heldout_shrinkage_truth_axes"] is not None]
    smallest: dict[str, Any] = {}
    for tr in trials:
        eff = tr["truth"]["effect"]
        if tr["right"] and tr["truth"]["magnitude"]:
            (key, val), = tr["truth"]["magnitude"].items()
            if eff not in smallest or val < smallest[eff]["value"]:
                smallest[eff] = {"key": key, "value": val, "seed": tr["seed"]}
    per_effect = {t: {"trials": sum(row.values()), "right": row[expected_verdict(t)]} for t, row in confusion.items()}
    return {
        "trials": n,
        "accuracy": right / n if n else None,
        "false_alarms_on_none": alarms / len(nones) if nones else None,
        "n_none": len(nones),
        "per_effect": per_effect,
        "confusion": confusion,
        "heldout_shrinkage": {
            "median": float(np.median(real)) if real else None,
            "quartiles": [float(np.percentile(real, 25)), float(np.percentile(real, 75))] if real else None,
            "values": [float(x) for x in real],
        },
        "smallest_detected": smallest,
    }


def blind(trials: int, *, start: int = 0, jobs: int = 0, suite: str = "standard",
          progress: Callable[[str], None] | None = None) -> BlindResult:
    """Run ``trials`` blind trials with seeds start, start+1, ... on ``jobs`` processes (0: all cores).

    Parameters
    ----------
    trials : int
        Number of scenarios, >= 1.
    start : int, optional
        Seed of the first scenario, >= 0.
    jobs : int, optional
        Worker processes (spawned); 0 for one per core.  With one worker or
        one trial, the trials run in this process.
    suite : str, optional
        The protocol suite every scenario is recorded with.
    progress : callable, optional
        Called with one line per finished trial (true effect -> verdict).

    Returns
    -------
    BlindResult
        The score (:func:`score`) and every trial, in seed order.

    Raises
    ------
    InputError
        ``trials`` < 1, ``jobs`` < 0 or ``start`` < 0, or an unknown suite.
    IdentificationError
        A scenario whose classical model cannot be identified.
    """
    if trials < 1 or jobs < 0 or start < 0:
        raise InputError(f"blind needs trials >= 1, jobs >= 0 and start >= 0, got {trials}, {jobs}, {start}")
    seeds = list(range(start, start + trials))
    workers = jobs or os.cpu_count() or 1
    results: list[dict[str, Any]] = []
    if workers == 1 or trials == 1:
        for s in seeds:
            results.append(run_trial(s, suite))
            if progress:
                progress(f"trial {s}: {results[-1]['truth']['effect']} -> {results[-1]['verdict']['effect']}")
    else:
        import multiprocessing as mp

        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
            for res in pool.map(run_trial, seeds, [suite] * len(seeds)):
                results.append(res)
                if progress:
                    progress(f"trial {res['seed']}: {res['truth']['effect']} -> {res['verdict']['effect']}")
    return BlindResult(suite=suite, seeds=(start, start + trials - 1), score=score(results), trials=tuple(results))
