"""Selection: which candidates the data support, by leave-one-unit-out error with the classical model re-adjusted.

For a set of candidates, each unit is predicted from the normal equations
of the other units (:class:`~mbwpipe.diagnose.candidates.Design`); the score
is the mean squared prediction error in noise powers (1 = the noise floor).
The first candidate is accepted when it removes at least ``ACCEPT_FRACTION``
of the classical model's excess over the noise floor, a second when it
removes ``SECOND_FRACTION`` more; ``none`` when the excess is below
``STRUCTURED``, ``unexplained`` when it is above and no candidate is accepted.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from .candidates import CANDIDATES, Design, Unit
from .records import FloatArray

ACCEPT_FRACTION = 0.5  # of the excess residual power, first effect
SECOND_FRACTION = 0.25  # of the original excess, for a second effect
STRUCTURED = 0.5  # excess power (in noise powers) above which a residual is structured
TESTED_EXCESS = 0.2 * STRUCTURED  # below this excess no candidate is accepted
AXIS_GAIN = 0.25  # an axis is affected when the chosen effects remove this much power (noise powers) per sample
AXIS_SHARE = 0.2  # ... and at least this share of the axis's excess
RIDGE = 1e-8  # relative ridge of the scaled normal equations


def columns(design: Design, chosen: Sequence[str]) -> list[int]:
    """The design columns of the classical sensitivities and of the chosen candidates.

    Parameters
    ----------
    design : Design
        The normal equations.
    chosen : sequence of str
        Candidate names (drift has no columns).

    Returns
    -------
    list of int
    """
    cols = list(range(design.n_theta))
    for cname in chosen:
        if cname in design.blocks:
            cols += design.blocks[cname]
    return cols


def _summed(blocks: FloatArray, train: Sequence[int], drift: bool) -> FloatArray:
    """The sum over the training units and the outputs, added in a fixed order (unit by unit, output by output)."""
    total: Any = 0
    for u in train:
        part: Any = 0
        for block in blocks[u, int(drift)]:
            part = part + block
        total = total + part
    return np.asarray(total)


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
    G = _summed(design.G, train, drift)[np.ix_(cols, cols)]
    b = _summed(design.b, train, drift)[cols]
    d = np.sqrt(np.maximum(np.diag(G), 1e-300))
    Gs = G / np.outer(d, d) + RIDGE * np.eye(len(cols))
    return np.linalg.solve(Gs, b / d) / d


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
    out = []
    for i in range(design.G.shape[2]):
        G = design.G[u, int(drift), i][np.ix_(cols, cols)]
        b = design.b[u, int(drift), i][cols]
        c = float(design.c[u, int(drift), i])
        out.append(max(c - 2 * float(beta @ b) + float(beta @ G @ beta), 0.0))
    return np.array(out)


def cv(design: Design, units: Sequence[Unit], chosen: Sequence[str]) -> tuple[float, list[FloatArray]]:
    """Leave-one-unit-out score of the classical model with ``chosen``, and each unit's errors.

    Parameters
    ----------
    design : Design
        The normal equations.
    units : sequence of (int, ndarray of bool)
        The held-out units.
    chosen : sequence of str
        The candidates added.

    Returns
    -------
    (float, list of ndarray)
        Mean squared prediction error in noise powers (1 = the noise floor), and per unit the errors per output.
    """
    cols = columns(design, chosen)
    drift = "drift" in chosen
    errs = []
    total = 0.0
    for u in range(len(units)):
        train = [v for v in range(len(units)) if v != u]
        beta = solve(design, train, cols, drift)
        e = unit_error(design, u, beta, cols, drift)
        errs.append(e)
        total += float(e.sum())
    n_out = len(errs[0])
    return total / (sum(design.rows) * n_out), errs


def select(design: Design, units: Sequence[Unit], excitation: dict[str, bool]) -> dict[str, Any]:
    """The verdict, each candidate's figures and the chosen candidates (see the module docstring).

    Parameters
    ----------
    design : Design
        The normal equations.
    units : sequence of (int, ndarray of bool)
        The held-out units.
    excitation : dict of str to bool
        Whether the data can test each candidate.

    Returns
    -------
    dict
        ``verdict`` (effect, effects, axes indices and scores), ``candidates``, ``chosen``.
    """
    cv0, _ = cv(design, units, [])
    excess0 = cv0 - 1.0
    cands: dict[str, Any] = {}
    scores: dict[str, float] = {}
    for cand in CANDIDATES:
        if not excitation[cand]:
            cands[cand] = {"status": "insufficient excitation"}
            continue
        cv1_, _ = cv(design, units, [cand])
        scores[cand] = cv1_
        frac = (cv0 - cv1_) / excess0 if excess0 > 0 else 0.0
        cands[cand] = {"status": "tested", "cv_power_over_noise": cv1_, "explained_fraction": frac}
    chosen: list[str] = []
    if excess0 > TESTED_EXCESS and scores:
        best = min(scores, key=scores.__getitem__)
        if (cv0 - scores[best]) >= ACCEPT_FRACTION * excess0:
            chosen.append(best)
            cv1 = scores[best]
            second = {}
            for cand in scores:
                if cand == best:
                    continue
                cv2, _ = cv(design, units, [best, cand])
                second[cand] = cv2
                cands[cand]["with_" + best] = {"cv_power_over_noise": cv2,
                                               "explained_fraction": (cv1 - cv2) / excess0}
            if second:
                nxt = min(second, key=second.__getitem__)
                if (cv1 - second[nxt]) >= SECOND_FRACTION * excess0:
                    chosen.append(nxt)
    remaining = (min(cv(design, units, chosen)[0], cv0) - 1.0) if chosen else excess0
    if chosen:
        verdict = chosen[0]
    elif excess0 >= STRUCTURED:
        verdict = "unexplained"
    else:
        verdict = "none"
    axes = affected_axes(design, units, chosen)
    return {
        "verdict": {"effect": verdict, "effects": chosen or [verdict], "axes": axes,
                    "classical_cv_power_over_noise": cv0, "remaining_excess_power_over_noise": remaining,
                    "structured_remainder": bool(chosen and remaining >= STRUCTURED)},
        "candidates": cands,
        "chosen": chosen,
    }


def affected_axes(design: Design, units: Sequence[Unit], chosen: Sequence[str]) -> list[int]:
    """Indices of the outputs whose held-out error the chosen candidates reduce (``AXIS_GAIN``, ``AXIS_SHARE``).

    Parameters
    ----------
    design : Design
        The normal equations.
    units : sequence of (int, ndarray of bool)
        The held-out units.
    chosen : sequence of str
        The chosen candidates.

    Returns
    -------
    list of int
    """
    if not chosen:
        return []
    _, base = cv(design, units, [])
    _, aug = cv(design, units, chosen)
    b = np.sum(base, axis=0)
    a = np.sum(aug, axis=0)
    rows = sum(design.rows)
    gain = (b - a) / rows
    return [i for i in range(len(b)) if gain[i] > AXIS_GAIN and (b[i] - a[i]) > AXIS_SHARE * max(b[i] - rows, 1e-12)]
