"""Selection: which effects the data support, by leave-one-unit-out error with the classical model re-adjusted.

For a set of forms (:data:`~mbwpipe.diagnose.candidates.FORMS`), each unit is
predicted from the normal equations of the other units
(:class:`~mbwpipe.diagnose.candidates.Design`); the score is the mean squared
prediction error in noise powers (1 = the noise floor).

Forward selection with backward re-testing: at each step the family (in its
best form) that lowers the score most enters when it removes at least
``ADD_FRACTION`` of the current excess over the noise floor, and at least
``ADD_FLOOR`` (drift, a per-record nuisance that also soaks up slow misfit
of any kind, ``DRIFT_MARGIN`` times that); then the forms of the families already in are re-chosen,
and a family whose removal now costs less than the same margin leaves (an
effect accepted early is dropped when a later one explains its part).
``none`` when the classical excess is below ``STRUCTURED``, ``unexplained``
when it is above and no family enters.

The gap is attributed among the found effects by their Shapley values: the
drop of the score each brings, averaged over every order of addition
(order-independent; the shares and the remainder add up to the classical
excess).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from .candidates import CANDIDATES, FORMS, Design, Unit, form_key
from .records import FloatArray

ADD_FRACTION = 0.1  # of the current excess residual power: the margin for entering and for staying
ADD_FLOOR = 0.1  # noise powers: the smallest margin
STRUCTURED = 0.5  # excess power (in noise powers) above which a residual is structured
TESTED_EXCESS = 0.2 * STRUCTURED  # below this excess no candidate is accepted
AXIS_GAIN = 0.25  # an axis is affected when an effect removes this much power (noise powers) per sample
AXIS_SHARE = 0.2  # ... and at least this share of the axis's excess
RIDGE = 1e-4  # relative ridge of the scaled normal equations (the drift variant is ill-conditioned below)
DRIFT_MARGIN = 2.0  # drift, a per-record nuisance that also soaks up slow misfit, needs twice the margin
DRIFT = form_key("drift", FORMS["drift"][0])


def family(key: str) -> str:
    """The family of a form key (``"creep/output"`` -> ``"creep"``).

    Parameters
    ----------
    key : str
        A form key (:func:`~mbwpipe.diagnose.candidates.form_key`).

    Returns
    -------
    str
    """
    return key.split("/", 1)[0]


def form(key: str) -> str:
    """The form of a form key (``"creep/output"`` -> ``"output"``).

    Parameters
    ----------
    key : str
        A form key.

    Returns
    -------
    str
    """
    return key.split("/", 1)[1]


def columns(design: Design, chosen: Sequence[str]) -> list[int]:
    """The design columns of the classical sensitivities and of the chosen forms.

    Parameters
    ----------
    design : Design
        The normal equations.
    chosen : sequence of str
        Form keys (drift has no columns).

    Returns
    -------
    list of int
    """
    cols = list(range(design.n_theta))
    for key in chosen:
        cols += design.blocks.get(key, [])
    return cols


def _ridged(G: FloatArray, b: FloatArray) -> FloatArray:
    """Solutions of the systems G[u] beta = b[u], each scaled to a unit diagonal and ridged by ``RIDGE``."""
    d = np.sqrt(np.maximum(np.einsum("ujj->uj", G), 1e-300))
    Gs = G / (d[:, :, None] * d[:, None, :]) + RIDGE * np.eye(G.shape[1])[None]
    return np.linalg.solve(Gs, (b / d)[:, :, None])[:, :, 0] / d


def solve(design: Design, train: Sequence[int], cols: list[int], drift: bool) -> FloatArray:
    """Least-squares coefficients of the columns ``cols`` on the training units (scaled, lightly ridged).

    Parameters
    ----------
    design : Design
        The normal equations.
    train : sequence of int
        The training units.
    cols : list of int
        The columns.
    drift : bool
        Use the variant with the drift nuisance projected out.

    Returns
    -------
    ndarray, shape (len(cols),)
    """
    tr = list(train)
    G = np.sum(design.G_outputs[tr, int(drift)], axis=0)[np.ix_(cols, cols)]
    b = np.sum(design.b_outputs[tr, int(drift)], axis=0)[cols]
    return _ridged(G[None], b[None])[0]


def unit_error(design: Design, u: int, beta: FloatArray, cols: list[int], drift: bool) -> FloatArray:
    """Per-output squared error of unit ``u`` predicted with coefficients ``beta``, in noise powers times samples.

    Parameters
    ----------
    design : Design
        The normal equations.
    u : int
        The unit.
    beta : ndarray
        Coefficients of ``cols``.
    cols : list of int
        The columns.
    drift : bool
        The nuisance variant.

    Returns
    -------
    ndarray, shape (n,)
    """
    G = design.G[u, int(drift)][:, cols][:, :, cols]
    b = design.b[u, int(drift)][:, cols]
    c = design.c[u, int(drift)]
    return np.maximum(c - 2 * (b @ beta) + np.einsum("j,ijk,k->i", beta, G, beta), 0.0)


def cv(design: Design, units: Sequence[Unit], chosen: Sequence[str]) -> tuple[float, list[FloatArray]]:
    """Leave-one-unit-out score of the classical model with ``chosen``, and each unit's errors.

    Parameters
    ----------
    design : Design
        The normal equations.
    units : sequence of (int, ndarray of bool)
        The held-out units.
    chosen : sequence of str
        The forms added (form keys).

    Returns
    -------
    (float, list of ndarray)
        Mean squared prediction error in noise powers (1 = the noise floor), and per unit the errors per output.
    """
    cols = columns(design, chosen)
    v = int(DRIFT in chosen)
    ix = np.asarray(cols)
    Gu = design.G_outputs[:, v][:, ix][:, :, ix]  # (units, p, p)
    bu = design.b_outputs[:, v][:, ix]
    # every unit's training equations at once: all units but it (the total minus its own)
    G = np.sum(Gu, axis=0)[None] - Gu
    b = np.sum(bu, axis=0)[None] - bu
    beta = _ridged(G, b)  # (units, p)
    Go = design.G[:, v][:, :, ix][:, :, :, ix]  # (units, n, p, p)
    bo = design.b[:, v][:, :, ix]
    co = design.c[:, v]
    e = co - 2 * np.einsum("uip,up->ui", bo, beta) + np.einsum("up,uipq,uq->ui", beta, Go, beta)
    errs = list(np.maximum(e, 0.0))
    total = float(np.sum(np.maximum(e, 0.0)))
    return total / (sum(design.rows) * design.n_outputs), errs


def _margin(score: float, fam: str) -> float:
    m = max(ADD_FRACTION * (score - 1.0), ADD_FLOOR)
    return m * DRIFT_MARGIN if fam == "drift" else m


def forward_backward(design: Design, units: Sequence[Unit], families: Sequence[str]
                     ) -> tuple[list[str], list[dict[str, Any]]]:
    """The forms chosen by forward selection with backward re-testing (the module docstring), and its steps.

    Parameters
    ----------
    design : Design
        The normal equations.
    units : sequence of (int, ndarray of bool)
        The held-out units.
    families : sequence of str
        The families the data can test.

    Returns
    -------
    (list of str, list of dict)
        The chosen form keys in order of entry, and the steps (``add`` / ``drop``, the form, the score after).
    """
    score: dict[tuple[str, ...], float] = {}

    def s(keys: Sequence[str]) -> float:
        k = tuple(sorted(keys))
        if k not in score:
            score[k] = cv(design, units, k)[0]
        return score[k]

    def best_form(fam: str, others: Sequence[str]) -> tuple[float, str]:
        return min((s([*others, form_key(fam, f)]), form_key(fam, f)) for f in FORMS[fam])

    chosen: list[str] = []
    steps: list[dict[str, Any]] = []
    cur = s([])
    if cur - 1.0 <= TESTED_EXCESS:
        return chosen, steps
    for _ in range(4 * len(CANDIDATES)):  # a bound; every step lowers the score by a margin
        rest = [f for f in families if f not in {family(c) for c in chosen}]
        if not rest:
            break
        gains = [(cur - val - _margin(cur, f), val, key) for f in rest for val, key in [best_form(f, chosen)]]
        excess_gain, new, key = max(gains)
        if excess_gain < 0:
            break
        chosen.append(key)
        cur = new
        steps.append({"step": "add", "form": key, "cv_power_over_noise": cur})
        for idx in range(len(chosen) - 1):  # the forms of the others, given the newcomer
            others = chosen[:idx] + chosen[idx + 1:]
            val, key2 = best_form(family(chosen[idx]), others)
            if val < cur and key2 != chosen[idx]:
                chosen[idx] = key2
                cur = val
                steps.append({"step": "reform", "form": key2, "cv_power_over_noise": cur})
        dropped = True
        while dropped and len(chosen) > 1:
            dropped = False
            for key3 in chosen[:-1]:
                without = [c for c in chosen if c != key3]
                cw = s(without)
                if cw - cur < _margin(cw, family(key3)):
                    chosen, cur, dropped = without, cw, True
                    steps.append({"step": "drop", "form": key3, "cv_power_over_noise": cur})
                    break
    return chosen, steps


def shapley(design: Design, units: Sequence[Unit], chosen: Sequence[str]) -> dict[str, float]:
    """Each chosen form's Shapley value: its drop of the leave-one-out score averaged over the orders of addition.

    Parameters
    ----------
    design : Design
        The normal equations.
    units : sequence of (int, ndarray of bool)
        The held-out units.
    chosen : sequence of str
        The chosen form keys.

    Returns
    -------
    dict of str to float
        Noise powers; they add up to the score without them minus the score with them all.
    """
    m = len(chosen)
    score = {S: cv(design, units, list(S))[0] for r in range(m + 1) for S in itertools.combinations(chosen, r)}
    out = {}
    for e in chosen:
        rest = [c for c in chosen if c != e]
        val = 0.0
        for r in range(m):
            w = math.factorial(r) * math.factorial(m - r - 1) / math.factorial(m)
            for S in itertools.combinations(rest, r):
                with_e = tuple(c for c in chosen if c in S or c == e)
                val += w * (score[S] - score[with_e])
        out[e] = val
    return out


def select(design: Design, units: Sequence[Unit], excitation: dict[str, bool]) -> dict[str, Any]:
    """The verdict, each candidate's figures, the chosen forms and the attribution (see the module docstring).

    Parameters
    ----------
    design : Design
        The normal equations.
    units : sequence of (int, ndarray of bool)
        The held-out units.
    excitation : dict of str to bool
        Whether the data can test each family.

    Returns
    -------
    dict
        ``verdict`` (effect, effects, forms, per-effect axes indices, scores), ``candidates``, ``chosen``
        (form keys), ``attribution`` and ``steps``.
    """
    cv0, _ = cv(design, units, [])
    excess0 = cv0 - 1.0
    cands: dict[str, Any] = {}
    testable = [f for f in CANDIDATES if excitation[f]]
    for fam in CANDIDATES:
        if not excitation[fam]:
            cands[fam] = {"status": "insufficient excitation"}
            continue
        alone = {form(k): cv(design, units, [k])[0] for k in (form_key(fam, f) for f in FORMS[fam])}
        best = min(alone, key=alone.__getitem__)
        cands[fam] = {"status": "tested", "best_form": best, "cv_power_over_noise": alone[best],
                      "explained_fraction": (cv0 - alone[best]) / excess0 if excess0 > 0 else 0.0,
                      "forms_cv_power_over_noise": alone}
    chosen, steps = forward_backward(design, units, testable) if excess0 > TESTED_EXCESS else ([], [])
    values = shapley(design, units, chosen) if chosen else {}
    order = sorted(chosen, key=lambda k: (-values[k], CANDIDATES.index(family(k))))
    final = cv(design, units, chosen)[0] if chosen else cv0
    remaining = final - 1.0
    for k in chosen:
        cands[family(k)]["chosen_form"] = form(k)
    if order:
        verdict = family(order[0])
    elif excess0 >= STRUCTURED:
        verdict = "unexplained"
    else:
        verdict = "none"
    per_effect = effect_axes(design, units, order)
    axes = sorted({i for v in per_effect.values() for i in v})
    attribution = {
        "classical_excess_power_over_noise": excess0,
        "shares": {family(k): (values[k] / excess0 if excess0 > 0 else 0.0) for k in order},
        "remaining_share": (remaining / excess0) if excess0 > 0 else 0.0,
        "method": "Shapley values of the leave-one-record-out error: each effect's drop of it averaged over "
                  "every order of addition, as a share of the classical model's excess over the noise floor",
    }
    return {
        "verdict": {"effect": verdict, "effects": [family(k) for k in order] or [verdict],
                    "forms": {family(k): form(k) for k in order},
                    "effect_axes": {family(k): per_effect[k] for k in order}, "axes": axes,
                    "classical_cv_power_over_noise": cv0, "remaining_excess_power_over_noise": remaining,
                    "structured_remainder": bool(chosen and remaining >= STRUCTURED)},
        "candidates": cands,
        "chosen": order,
        "attribution": attribution,
        "steps": steps,
    }


def _axes_gained(design: Design, base: FloatArray, aug: FloatArray) -> list[int]:
    rows = sum(design.rows)
    gain = (base - aug) / rows
    return [i for i in range(len(base))
            if gain[i] > AXIS_GAIN and (base[i] - aug[i]) > AXIS_SHARE * max(base[i] - rows, 1e-12)]


def effect_axes(design: Design, units: Sequence[Unit], chosen: Sequence[str]) -> dict[str, list[int]]:
    """Per chosen form, the outputs whose held-out error it reduces beside the others.

    On output i, removing it from the model must raise the held-out error by ``AXIS_GAIN`` noise powers per
    sample and by ``AXIS_SHARE`` of that output's excess without it.

    Parameters
    ----------
    design : Design
        The normal equations.
    units : sequence of (int, ndarray of bool)
        The held-out units.
    chosen : sequence of str
        The chosen form keys.

    Returns
    -------
    dict of str to list of int
        A drift-only model's axes are those the drift terms reduce.
    """
    if not chosen:
        return {}
    aug = np.sum(cv(design, units, chosen)[1], axis=0)
    out = {}
    for k in chosen:
        # its share of what is left on the axis without it (the others may explain the rest)
        base = np.sum(cv(design, units, [c for c in chosen if c != k])[1], axis=0)
        out[k] = _axes_gained(design, base, aug)
    return out
