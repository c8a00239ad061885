"""How far: the held-out gap before and after the chosen effects, and the augmented model fitted on all units."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..formats.recording import Recording
from ..model import BoucWenParams, free_entries
from .candidates import CANDIDATES, Design, Unit
from .records import FloatArray, Record
from .selection import DRIFT, columns, family, form, select, solve, unit_error

SPLIT_FRACTION = 0.3  # with a single record, its last part held out


def heldout(design: Design, units: Sequence[Unit], records: Sequence[Record], rec: Recording,
            chosen: Sequence[str], split_note: str | None, sigma: FloatArray) -> dict[str, Any]:
    """The ``heldout`` section: each unit predicted by models fitted (and the effects chosen) without it.

    Parameters
    ----------
    design : Design
        The normal equations.
    units : sequence of (int, ndarray of bool)
        The held-out units.
    records : sequence of Record
        The records (names, output ranges).
    rec : Recording
        The recording (output names).
    chosen : sequence of str
        The effects chosen on all units (used when an inner selection is impossible).
    split_note : str or None
        How a single record was split, when it was.
    sigma : ndarray, shape (n,)
        Noise floor per output, µm.

    Returns
    -------
    dict
        RMS before and after per axis (µm, % of range), shrinkage, overall figures, held-out records.
    """
    n = rec.n_outputs
    before = np.zeros(n)
    after = np.zeros(n)
    rows = 0
    names: list[str] = []
    for u, (q, _) in enumerate(units):
        train = [v for v in range(len(units)) if v != u]
        sub_units = [units[v] for v in train]
        sub = design.subset(train)
        inner = select(sub, sub_units, {c: True for c in CANDIDATES}) if len(train) > 1 else {"chosen": list(chosen)}
        pick = inner["chosen"]
        cols0 = columns(design, [])
        b0 = solve(design, train, cols0, False)
        e0 = unit_error(design, u, b0, cols0, False)
        cols1 = columns(design, pick)
        b1 = solve(design, train, cols1, DRIFT in pick)
        e1 = unit_error(design, u, b1, cols1, DRIFT in pick)
        before += e0
        after += e1
        rows += design.rows[u]
        names.append(records[q].name if split_note is None else f"{records[q].name} (part {len(names) + 1})")
    rb = np.sqrt(before / max(rows, 1)) * sigma
    ra = np.sqrt(after / max(rows, 1)) * sigma
    rng = np.array([max(float(np.ptp(r.Y[:, i])) for r in records) for i in range(n)])
    overall_b = float(np.sqrt(np.mean(rb**2)))
    overall_a = float(np.sqrt(np.mean(ra**2)))
    out = {
        "records": names,
        "rms_before_um": {o: float(v) for o, v in zip(rec.outputs, rb)},
        "rms_after_um": {o: float(v) for o, v in zip(rec.outputs, ra)},
        "rms_before_pct": {o: float(100 * v / g) for o, v, g in zip(rec.outputs, rb, rng)},
        "rms_after_pct": {o: float(100 * v / g) for o, v, g in zip(rec.outputs, ra, rng)},
        "shrinkage": {o: float(1 - a / b) if b > 0 else 0.0 for o, a, b in zip(rec.outputs, ra, rb)},
        "overall": {"rms_before_um": overall_b, "rms_after_um": overall_a,
                    "shrinkage": float(1 - overall_a / overall_b) if overall_b > 0 else 0.0},
        "note": "leave-one-record-out: each record predicted by models re-adjusted, chosen and fitted without it "
                "(linearised around the classical model); offsets (and drift terms when drift is in the model) "
                "are fitted per record",
    }
    if split_note:
        out["split"] = split_note
    return out


def augmented(design: Design, units: Sequence[Unit], params: BoucWenParams, rec: Recording,
              chosen: Sequence[str], effect_axes: dict[str, list[int]]) -> tuple[BoucWenParams, list[dict[str, Any]]]:
    """The classical model re-adjusted with the chosen forms, fitted on every unit, and the effect tables.

    Parameters
    ----------
    design : Design
        The normal equations.
    units : sequence of (int, ndarray of bool)
        The units (all are used).
    params : BoucWenParams
        The classical model.
    rec : Recording
        The recording (output names).
    chosen : sequence of str
        The chosen form keys.
    effect_axes : dict of str to list of int
        Per chosen family, the outputs it acts on.

    Returns
    -------
    (BoucWenParams, list of dict)
        The re-adjusted model and the ``[[effects]]`` tables of the chosen effects in their forms (drift as a
        note).
    """
    cols = columns(design, chosen)
    beta = solve(design, list(range(len(units))), cols, DRIFT in chosen)
    mask = free_entries(*params.shape)
    stack = np.stack([params.D, params.A, params.B, params.Gamma])
    stack[mask] = stack[mask] + beta[: design.n_theta]
    new = BoucWenParams(D=stack[0], A=stack[1], B=stack[2], Gamma=stack[3], inputs=params.inputs,
                        outputs=params.outputs)
    coef = dict(zip(cols, beta))
    effects: list[dict[str, Any]] = []
    for key in chosen:
        fam, shape = family(key), form(key)
        axes = effect_axes.get(fam, [])
        names = [rec.outputs[i] for i in axes]
        if fam == "drift":
            effects.append({"type": "drift", "axes": names, "form": shape, "note": "record-specific nuisance, "
                            "fitted per record: not part of the predictive model"})
            continue
        if not axes:
            continue
        vals = [[float(coef[c]) for c in design.output_columns(key, i)] for i in axes]
        if fam == "creep":
            effects.append({"type": "creep", "axes": names, "driver": shape, "time_constants_s": list(design.creep_taus_s),
                            "weights": vals})
        elif fam == "asymmetry":
            driver, power = shape.split(", ")
            effects.append({"type": "asymmetry", "axes": names, "even_fraction": [v[0] for v in vals],
                            "driver": driver, "power": 2 if power == "quadratic" else 3})
        elif fam == "dynamics":
            modes = [design.modes[i] for i in axes]
            table: dict[str, Any] = {"type": "dynamics", "axes": names, "mode_hz": [m[0][0] for m in modes],
                                     "damping": [m[0][1] for m in modes], "amplifier_hz": 0.0,
                                     "fitted_gain": [v[0] for v in vals]}
            if shape != "one mode":
                # y = (1 - w) mode1(y) + w mode2(y), the lag a first-order amplifier (its time constant)
                w2 = [float(np.clip(v[1] / (v[0] + v[1]), 0.0, 1.0)) if v[0] + v[1] > 0 else 0.0 for v in vals]
                table.update({"mode2_hz": [m[1][0] for m in modes], "damping2": [m[1][1] for m in modes],
                              "weight2": w2, "fitted_gain": [v[0] + v[1] for v in vals]})
                lags = [v[2] for v in vals if v[2] > 0]
                if lags:
                    table["amplifier_hz"] = float(1.0 / (2 * np.pi * np.median(lags)))
            effects.append(table)
    return new, effects
