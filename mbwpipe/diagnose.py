"""diagnose: where the sim-to-real gap lies, which unmodelled effect causes it, how far it shrinks.

Given a recording and the identified classical model (../shared/DIAGNOSIS.md
gives the background):

1. *Where*: the residual r = y - y_model per transfer (output i, excited
   input j) by segment class (rising, falling, the first ``POST_REVERSAL_S``
   after a turning point, holds, fast records, positive and negative
   voltage), by rate and by frequency band, against the noise floor.
   Classes come from the signals, never from experiment names.
2. *Which*: each candidate effect of :data:`CANDIDATES` is a small physical
   augmentation, expressed by regressors that mirror the rig's effect of the
   same name (:mod:`mbwpipe.effects`): ``creep`` (sum of first-order
   elements at 0.1 .. 100 s on (D U)_i), ``asymmetry`` (s_i ((D U)_i/s_i)^2),
   ``dynamics`` (a bending mode per axis; f0 and damping profiled over a
   grid), ``drift`` (a ramp and a settling per record, record-specific
   nuisance).  A variable-addition test: the residual is regressed on the
   candidate's regressors *together with* the sensitivities of the
   classical model to its own parameters (the Bouc-Wen parameters
   re-adjust), so no candidate is credited for what a retuned classical
   model absorbs.  Candidates are compared by leave-one-record-out error
   (every prediction made without its record); one is accepted when it
   explains at least ``ACCEPT_FRACTION`` of the residual power above the
   noise floor; greedy, so a second can follow.  ``none`` when the residual
   is at the noise floor, ``unexplained`` when a structured residual remains
   that no candidate explains, ``insufficient excitation`` for a candidate
   the data cannot test.
3. *How far*: the held-out RMS gap before (classical model re-adjusted
   without the record) and after (augmented, chosen and fitted without the
   record), per axis and overall, and the shrinkage 1 - after/before.  With
   a single record, its later part (``SPLIT_FRACTION``) is held out, the
   simulation running through the earlier part so that the hysteresis state
   carries over.

Unknown initial state: the samples before the first turning point of each
record (the start-up segment, where a real rig's initial hysteresis state is
unknown) are left out of every fit and score.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import __version__
from ._filters import first_order, second_order
from .effects import REFERENCE_V
from .errors import InputError
from .formats.gap import Gap
from .formats.params import ParamsFile
from .formats.recording import Recording
from .model import BoucWenParams, simulate
from .paths import turning_points

FloatArray = NDArray[np.float64]
CANDIDATES = ("creep", "dynamics", "asymmetry", "drift")
VERDICTS = ("none", *CANDIDATES, "unexplained")
CREEP_TAUS_S = (0.1, 1.0, 10.0, 100.0)
MODE_GRID_HZ = tuple(float(f) for f in np.geomspace(300.0, 3000.0, 31))
DAMPING_GRID = (0.01, 0.02, 0.05, 0.1)
ACCEPT_FRACTION = 0.5  # of the excess residual power, first effect
SECOND_FRACTION = 0.25  # of the original excess, for a second effect
STRUCTURED = 0.5  # excess power (in noise powers) above which a residual is structured
POST_REVERSAL_S = 0.03
SPLIT_FRACTION = 0.3
FAST_HZ = 5.0
SLOW_RATE_HZ = 250.0  # slow records are thinned to about this rate for fitting


# --------------------------------------------------------------------------
# records
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class _Record:
    name: str
    t: FloatArray
    U: FloatArray
    Y: FloatArray
    excited: tuple[int, ...]
    fast: bool
    hold: bool
    keep: NDArray[np.bool_]  # samples used for fitting and scoring (start-up segment excluded)
    Ymodel: FloatArray


def _char_frequency(t: FloatArray, U: FloatArray) -> float:
    """Typical rate over twice the peak-to-peak: the frequency of an equivalent triangle, Hz."""
    ptp = np.ptp(U, axis=0)
    j = int(np.argmax(ptp))
    if ptp[j] <= 0:
        return 0.0
    rate = np.abs(np.diff(U[:, j])) / np.diff(t)
    return float(np.percentile(rate, 90) / (2 * ptp[j]))


def _is_hold(t: FloatArray, U: FloatArray) -> bool:
    """Has plateaus: long stretches (>= 1 s) where no input moves while some input is away from 0."""
    still = np.all(np.abs(np.diff(U, axis=0)) <= 1e-9 * max(1.0, float(np.abs(U).max())), axis=1)
    if not still.any():
        return False
    dt = np.diff(t)
    run = 0.0
    for s, d in zip(still, dt):
        run = run + d if s else 0.0
        if run >= 1.0:
            return True
    return False


def _start_mask(U: FloatArray, excited: tuple[int, ...]) -> NDArray[np.bool_]:
    keep = np.ones(U.shape[0], dtype=bool)
    if not excited:
        return keep
    j = excited[0]
    tp = turning_points(U[:, j], threshold=0.05 * float(np.ptp(U[:, j])))
    if tp.size:
        keep[: int(tp[0])] = False
    return keep


def _records(rec: Recording, params: BoucWenParams) -> list[_Record]:
    out = []
    for e in rec.experiments:
        moved = rec.moved_inputs(e)
        fast = _char_frequency(e.t, e.U) > FAST_HZ
        hold = _is_hold(e.t, e.U)
        Ym = simulate(params, e.U)
        keep = _start_mask(e.U, tuple(rec.inputs.index(m) for m in moved))
        out.append(_Record(e.name, e.t, e.U, e.Y, tuple(rec.inputs.index(m) for m in moved), fast, hold, keep, Ym))
    return out


def noise_floor(records: Sequence[_Record]) -> FloatArray:
    """Per-output white-noise RMS, µm: the first-difference estimator on the residual of the slow records."""
    n = records[0].Y.shape[1]
    parts: list[list[FloatArray]] = [[] for _ in range(n)]
    for r in records:
        if r.fast:
            continue
        res = r.Y - r.Ymodel
        d = np.diff(res, axis=0)
        for i in range(n):
            parts[i].append(d[:, i])
    if not parts[0]:
        for r in records:
            d = np.diff(r.Y - r.Ymodel, axis=0)
            for i in range(n):
                parts[i].append(d[:, i])
    sig = np.array([1.4826 * np.median(np.abs(np.concatenate(p))) / np.sqrt(2) for p in parts])
    return np.maximum(sig, 1e-6)


# --------------------------------------------------------------------------
# regressors: candidate effects and the classical model's sensitivities
# --------------------------------------------------------------------------


def _drive(params: BoucWenParams, U: FloatArray) -> FloatArray:
    return U @ params.D.T


def _creep_columns(params: BoucWenParams, t: FloatArray, U: FloatArray) -> FloatArray:
    v = _drive(params, U)
    out = np.zeros_like(v)
    for i in range(v.shape[1]):
        vi = np.ascontiguousarray(v[:, i])
        for tau in CREEP_TAUS_S:
            out[:, i] += first_order(vi, t, tau)
    return out


def _asym_columns(params: BoucWenParams, U: FloatArray) -> FloatArray:
    v = _drive(params, U)
    s = np.sum(np.abs(params.D), axis=1) * REFERENCE_V  # the rig's asymmetry form (mbwpipe.effects)
    s = np.where(s > 0, s, 1.0)
    return s * (v / s) ** 2


def _mode_columns(Ym: FloatArray, t: FloatArray, f0: float, zeta: float) -> FloatArray:
    dt = float(np.median(np.diff(t)))
    if f0 >= 0.45 / dt:
        return np.zeros_like(Ym)
    out = np.empty_like(Ym)
    for i in range(Ym.shape[1]):
        yi = np.ascontiguousarray(Ym[:, i])
        out[:, i] = second_order(yi, dt, f0, zeta) - yi
    return out


def _jacobian(params: BoucWenParams, U: FloatArray) -> FloatArray:
    """dY/dtheta (N, n, p) for the free Bouc-Wen parameters (central differences)."""
    n, k = params.shape
    mask = np.ones((4, n, k), dtype=bool)
    mask[2:, :, n:] = False
    base = np.stack([params.D, params.A, params.B, params.Gamma])
    cols = []
    for f, i, j in zip(*np.nonzero(mask)):
        h = 1e-6 * max(abs(base[f, i, j]), 1e-3 if f < 2 else 1e-5)
        st = base.copy()
        st[f, i, j] += h
        Yp = simulate(BoucWenParams(D=st[0], A=st[1], B=st[2], Gamma=st[3]), U)
        st[f, i, j] -= 2 * h
        Ym = simulate(BoucWenParams(D=st[0], A=st[1], B=st[2], Gamma=st[3]), U)
        cols.append((Yp - Ym) / (2 * h))
    return np.stack(cols, axis=2)


@dataclass
class _Design:
    """Per held-out unit and output, the projected normal equations of every column.

    ``Gi[u][drift][i]`` = X^T P X, ``bi`` = X^T P y, ``ci`` = y^T P y for unit u,
    output i, with the nuisance (offsets, and drift terms when ``drift``)
    projected out; the columns are the classical parameters' sensitivities
    then the candidates' regressors (``blocks``).
    """

    blocks: dict[str, list[int]]
    Gi: list[dict[bool, list[FloatArray]]]
    bi: list[dict[bool, list[FloatArray]]]
    ci: list[dict[bool, list[float]]]
    rows: list[int]
    n_theta: int
    modes: list[tuple[float, float]]

    def subset(self, keep: Sequence[int]) -> _Design:
        """The design restricted to some units (for the inner selection)."""
        return _Design(self.blocks, [self.Gi[u] for u in keep], [self.bi[u] for u in keep],
                       [self.ci[u] for u in keep], [self.rows[u] for u in keep], self.n_theta, self.modes)


def _nuisance(t: FloatArray, n: int, drift: bool) -> FloatArray:
    tt = t - t[0]
    cols = [np.ones_like(tt)]
    if drift:
        T = max(float(tt[-1]), 1e-9)
        cols += [tt / T, 1 - np.exp(-tt / 30.0)]
    return np.column_stack(cols)


def _project(N: FloatArray, A: FloatArray) -> FloatArray:
    """A minus its least-squares fit on the columns of N (the nuisance projected out)."""
    coef, *_ = np.linalg.lstsq(N, A, rcond=None)
    return A - N @ coef


# --------------------------------------------------------------------------
# results
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class Diagnosis:
    """The diagnosis (``gap``, format ``mbwpipe.gap``) and the augmented model with its effects."""

    gap: Gap
    params: BoucWenParams
    effects: tuple[dict[str, Any], ...] = field(default_factory=tuple)


def _segment_masks(r: _Record, j: int | None) -> dict[str, NDArray[np.bool_]]:
    N = r.t.size
    masks: dict[str, NDArray[np.bool_]] = {}
    if j is None:
        masks["at rest"] = np.ones(N, dtype=bool)
        return masks
    u = r.U[:, j]
    du = np.concatenate([[0.0], np.diff(u)])
    span = float(np.ptp(u))
    masks["rising"] = du > 1e-9 * max(span, 1.0)
    masks["falling"] = du < -1e-9 * max(span, 1.0)
    post = np.zeros(N, dtype=bool)
    for q in turning_points(u, threshold=0.05 * span):
        post |= (r.t >= r.t[q]) & (r.t < r.t[q] + POST_REVERSAL_S)
    masks["post-reversal"] = post
    if r.hold:
        still = np.abs(du) <= 1e-9 * max(span, 1.0)
        masks["hold"] = still & (np.abs(u) > 0.05 * span)
        masks["rest"] = still & (np.abs(u) <= 0.05 * span)
    masks["positive voltage"] = u > 0.05 * span
    masks["negative voltage"] = u < -0.05 * span
    if r.fast:
        masks["fast record"] = np.ones(N, dtype=bool)
    return masks


BANDS_HZ = ((0.0, 1.0), (1.0, 10.0), (10.0, 100.0), (100.0, 1000.0), (1000.0, np.inf))


def _band_rms(res: FloatArray, dt: float) -> list[float]:
    N = res.size
    if N < 8:
        return [0.0] * len(BANDS_HZ)
    spec = np.fft.rfft(res - res.mean())
    f = np.fft.rfftfreq(N, dt)
    power = np.abs(spec) ** 2 / N**2 * 2
    return [float(np.sqrt(power[(f >= lo) & (f < hi)].sum())) for lo, hi in BANDS_HZ]


def _localise(records: Sequence[_Record], rec: Recording, sigma: FloatArray) -> dict[str, Any]:
    table: dict[str, Any] = {}
    bands: dict[str, Any] = {}
    rates: dict[str, Any] = {}
    for r in records:
        res = (r.Y - r.Ymodel)
        res = res - res[r.keep].mean(axis=0)
        js: list[int | None] = list(r.excited) if len(r.excited) == 1 else [None]
        label_in = rec.inputs[r.excited[0]] if len(r.excited) == 1 else ("all" if r.excited else "none")
        masks = _segment_masks(r, js[0])
        dt = float(np.median(np.diff(r.t)))
        for i, oname in enumerate(rec.outputs):
            key = f"{oname}<-{label_in}"
            cell = table.setdefault(key, {})
            for cls, m in masks.items():
                m = m & r.keep
                if m.sum() < 3:
                    continue
                acc = cell.setdefault(cls, [0.0, 0])
                acc[0] += float(np.sum(res[m, i] ** 2))
                acc[1] += int(m.sum())
            b = bands.setdefault(key, np.zeros(len(BANDS_HZ)))
            bands[key] = np.sqrt(b**2 + np.square(_band_rms(res[r.keep, i], dt)))
            if js[0] is not None:
                rate = np.abs(np.gradient(r.U[:, js[0]], r.t))
                edges = (0.0, 1.0, 100.0, 1000.0, 10000.0, np.inf)
                rc = rates.setdefault(key, [[0.0, 0] for _ in range(len(edges) - 1)])
                for q in range(len(edges) - 1):
                    m = r.keep & (rate >= edges[q]) & (rate < edges[q + 1])
                    rc[q][0] += float(np.sum(res[m, i] ** 2))
                    rc[q][1] += int(m.sum())
    out: dict[str, Any] = {}
    for key, cell in table.items():
        i = rec.outputs.index(key.split("<-")[0])
        out[key] = {cls: {"rms_um": float(np.sqrt(s / c)), "rms_over_noise": float(np.sqrt(s / c) / sigma[i]),
                          "samples": c} for cls, (s, c) in cell.items()}
    return {
        "segments": out,
        "frequency_bands_hz": [[lo, None if np.isinf(hi) else hi] for lo, hi in BANDS_HZ],
        "band_rms_um": {k: [float(x) for x in v] for k, v in bands.items()},
        "rate_bins_v_per_s": [0.0, 1.0, 100.0, 1000.0, 10000.0, None],
        "rate_rms_um": {k: [float(np.sqrt(s / c)) if c else None for s, c in v] for k, v in rates.items()},
        "noise_floor_um": {o: float(s) for o, s in zip(rec.outputs, sigma)},
    }


# --------------------------------------------------------------------------
# entry point
# --------------------------------------------------------------------------


def diagnose(rec: Recording, params: BoucWenParams, *, progress: Callable[[str], None] | None = None) -> Diagnosis:
    """Diagnose the gap between ``rec`` and the classical model ``params`` (see the module docstring)."""
    say = progress or (lambda _s: None)
    if (params.inputs, params.outputs) != (rec.inputs, rec.outputs):
        raise InputError(f"the parameters are for inputs {list(params.inputs)} / outputs {list(params.outputs)}, "
                         f"the recording has {list(rec.inputs)} / {list(rec.outputs)}")
    say("classical model on every record")
    records = _records(rec, params)
    records = [r for r in records if r.excited or r.t[-1] - r.t[0] > 1.0]
    if not records:
        raise InputError("no record to diagnose: nothing moves and nothing lasts")
    sigma = noise_floor(records)
    say("where: residual by segment, rate and band")
    where = _localise(records, rec, sigma)
    # held-out units: records, or the two parts of a single record
    units: list[tuple[int, NDArray[np.bool_]]] = []
    split_note = None
    if len(records) == 1:
        r = records[0]
        cut = r.t[0] + (1 - SPLIT_FRACTION) * (r.t[-1] - r.t[0])
        units = [(0, r.keep & (r.t < cut)), (0, r.keep & (r.t >= cut))]
        split_note = (f"one record: its last {int(SPLIT_FRACTION * 100)} % is held out, the simulation running "
                      "through the earlier part so that the hysteresis state carries over")
    else:
        units = [(q, r.keep) for q, r in enumerate(records)]
    excitation = {
        "creep": any(r.hold for r in records) or any(r.t[-1] - r.t[0] >= 30 for r in records),
        "dynamics": any(r.fast for r in records),
        "asymmetry": any(r.excited and np.min(r.U) < -0.2 * np.ptp(r.U) and np.max(r.U) > 0.2 * np.ptp(r.U)
                         for r in records),
        "drift": sum(r.t[-1] - r.t[0] for r in records) >= 10.0,
    }
    say("which: candidate effects, leave-one-record-out")
    design = _build(records, units, params, sigma, excitation)
    choice = _select(design, units, excitation)
    say("how far: held-out gap before and after")
    verdict = dict(choice["verdict"])
    verdict["axes"] = [rec.outputs[i] for i in verdict["axes"]]
    heldout = _heldout(design, units, records, rec, choice["chosen"], split_note, sigma)
    aug_params, effects = _augmented(design, units, params, rec, choice["chosen"])
    gap = Gap(
        inputs=tuple(rec.inputs), outputs=tuple(rec.outputs), verdict=verdict, candidates=choice["candidates"],
        where=where, heldout=heldout,
        method={
            "test": "variable addition with the classical model's parameter sensitivities, leave-one-record-out",
            "accept_fraction": ACCEPT_FRACTION, "second_fraction": SECOND_FRACTION,
            "structured_excess": STRUCTURED, "start_up": "samples before the first turning point are left out",
        },
        augmented={"effects": list(effects),
                   "note": "the classical parameters re-adjusted together with the chosen effects"},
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
                      effects=tuple(e for e in result.effects if e["type"] != "drift"))


# --------------------------------------------------------------------------
# design: projected normal equations per held-out unit and output
# --------------------------------------------------------------------------


def _build(records: Sequence[_Record], units: Sequence[tuple[int, NDArray[np.bool_]]], params: BoucWenParams,
           sigma: FloatArray, excitation: dict[str, bool]) -> _Design:
    n = params.n_outputs
    thin = [_thin_slice(r) for r in records]
    jac = [_jacobian(params, np.ascontiguousarray(r.U[s])) for r, s in zip(records, thin)]
    p = jac[0].shape[2]
    extra: dict[str, list[FloatArray]] = {"creep": [], "asymmetry": [], "dynamics": []}
    for r, s in zip(records, thin):
        t, U = r.t[s], np.ascontiguousarray(r.U[s])
        extra["creep"].append(_creep_columns(params, t, U))
        extra["asymmetry"].append(_asym_columns(params, U))
    # dynamics: per axis, the mode (f0, damping) that best explains the residual of the fast records:
    # a grid, then a local refinement (the ringing's phase needs f0 to better than a few %)
    fast = [(r, s) for r, s in zip(records, thin) if r.fast]

    def mode_sse(i: int, f0: float, z: float) -> float:
        num = den = sse0 = 0.0
        for r, s in fast:
            col = _mode_columns(r.Ymodel[s][:, [i]], r.t[s], f0, z)[:, 0]
            res = r.Y[s, i] - r.Ymodel[s, i]
            col = col - col.mean()
            res = res - res.mean()
            num += float(col @ res)
            den += float(col @ col)
            sse0 += float(res @ res)
        return sse0 - (num * num / den if den > 0 else 0.0)

    best_mode = []
    for i in range(n):
        if not fast:
            best_mode.append((MODE_GRID_HZ[0], DAMPING_GRID[0]))
            continue
        _, f0, z = min((mode_sse(i, f, zz), f, zz) for f in MODE_GRID_HZ for zz in DAMPING_GRID)
        from scipy.optimize import minimize

        res = minimize(lambda v: mode_sse(i, float(np.exp(v[0])), float(np.clip(np.exp(v[1]), 1e-3, 0.5))),
                       x0=[np.log(f0), np.log(z)], method="Nelder-Mead",
                       options={"xatol": 1e-4, "fatol": 1e-12, "maxiter": 200})
        best_mode.append((float(np.exp(res.x[0])), float(np.clip(np.exp(res.x[1]), 1e-3, 0.5))))
    for r, s in zip(records, thin):
        cols = np.zeros((r.t[s].size, n))
        if r.fast:
            for i, (f0, z) in enumerate(best_mode):
                cols[:, i] = _mode_columns(r.Ymodel[s][:, [i]], r.t[s], f0, z)[:, 0]
        extra["dynamics"].append(cols)
    ncol = p
    blocks: dict[str, list[int]] = {}
    for cand in ("creep", "asymmetry", "dynamics"):
        blocks[cand] = list(range(ncol, ncol + n))
        ncol += n
    Gi: list[dict[bool, list[FloatArray]]] = []
    bi: list[dict[bool, list[FloatArray]]] = []
    ci: list[dict[bool, list[float]]] = []
    rows: list[int] = []
    for q, mask in units:
        r, s = records[q], thin[q]
        m = mask[s]
        t = r.t[s][m]
        res = (r.Y[s] - r.Ymodel[s])[m]
        Giu: dict[bool, list[FloatArray]] = {}
        biu: dict[bool, list[FloatArray]] = {}
        ciu: dict[bool, list[float]] = {}
        for drift in (False, True):
            N = _nuisance(t, n, drift)
            Gs, bs, cs = [], [], []
            for i in range(n):
                X = np.zeros((t.size, ncol))
                X[:, :p] = jac[q][m, i, :]
                for cand in ("creep", "asymmetry", "dynamics"):
                    X[:, blocks[cand][i]] = extra[cand][q][m, i]
                X /= sigma[i]
                y = res[:, i] / sigma[i]
                Xp = _project(N, X)
                yp = _project(N, y[:, None])[:, 0]
                Gs.append(Xp.T @ Xp)
                bs.append(Xp.T @ yp)
                cs.append(float(yp @ yp))
            Giu[drift], biu[drift], ciu[drift] = Gs, bs, cs
        Gi.append(Giu)
        bi.append(biu)
        ci.append(ciu)
        rows.append(int(m.sum()))
    return _Design(blocks, Gi, bi, ci, rows, p, best_mode)


def _thin_slice(r: _Record) -> slice:
    if r.fast:
        return slice(None)
    rate = (r.t.size - 1) / max(float(r.t[-1] - r.t[0]), 1e-12)
    step = max(1, int(round(rate / SLOW_RATE_HZ)))
    return slice(None, None, step)


def _cols(design: _Design, chosen: Sequence[str]) -> list[int]:
    cols = list(range(design.n_theta))
    for cname in chosen:
        if cname in design.blocks:
            cols += design.blocks[cname]
    return cols


def _solve(design: _Design, train: Sequence[int], cols: list[int], drift: bool) -> FloatArray:
    G = np.asarray(sum(sum(design.Gi[u][drift]) for u in train))[np.ix_(cols, cols)]
    b = np.asarray(sum(sum(design.bi[u][drift]) for u in train))[cols]
    d = np.sqrt(np.maximum(np.diag(G), 1e-300))
    Gs = G / np.outer(d, d) + 1e-8 * np.eye(len(cols))
    return np.linalg.solve(Gs, b / d) / d


def _unit_error(design: _Design, u: int, beta: FloatArray, cols: list[int], drift: bool) -> FloatArray:
    """Per-output weighted squared error of unit u."""
    out = []
    for i in range(len(design.Gi[u][drift])):
        G = design.Gi[u][drift][i][np.ix_(cols, cols)]
        b = design.bi[u][drift][i][cols]
        c = design.ci[u][drift][i]
        out.append(max(c - 2 * float(beta @ b) + float(beta @ G @ beta), 0.0))
    return np.array(out)


def _cv(design: _Design, units: Sequence[tuple[int, NDArray[np.bool_]]], chosen: Sequence[str]) -> tuple[float, list[FloatArray]]:
    cols = _cols(design, chosen)
    drift = "drift" in chosen
    errs = []
    total = 0.0
    for u in range(len(units)):
        train = [v for v in range(len(units)) if v != u]
        beta = _solve(design, train, cols, drift)
        e = _unit_error(design, u, beta, cols, drift)
        errs.append(e)
        total += float(e.sum())
    n_out = len(errs[0])
    return total / (sum(design.rows) * n_out), errs


def _select(design: _Design, units: Sequence[tuple[int, NDArray[np.bool_]]], excitation: dict[str, bool]) -> dict[str, Any]:
    cv0, _ = _cv(design, units, [])
    excess0 = cv0 - 1.0
    cands: dict[str, Any] = {}
    scores: dict[str, float] = {}
    for cand in CANDIDATES:
        if not excitation[cand]:
            cands[cand] = {"status": "insufficient excitation"}
            continue
        cv, _ = _cv(design, units, [cand])
        scores[cand] = cv
        frac = (cv0 - cv) / excess0 if excess0 > 0 else 0.0
        cands[cand] = {"status": "tested", "cv_power_over_noise": cv, "explained_fraction": frac}
    chosen: list[str] = []
    if excess0 > STRUCTURED * 0.2 and scores:
        best = min(scores, key=scores.__getitem__)
        if (cv0 - scores[best]) >= ACCEPT_FRACTION * excess0:
            chosen.append(best)
            cv1 = scores[best]
            second = {}
            for cand in scores:
                if cand == best:
                    continue
                cv2, _ = _cv(design, units, [best, cand])
                second[cand] = cv2
                cands[cand]["with_" + best] = {"cv_power_over_noise": cv2,
                                               "explained_fraction": (cv1 - cv2) / excess0}
            if second:
                nxt = min(second, key=second.__getitem__)
                if (cv1 - second[nxt]) >= SECOND_FRACTION * excess0:
                    chosen.append(nxt)
    remaining = (min(_cv(design, units, chosen)[0], cv0) - 1.0) if chosen else excess0
    if chosen:
        verdict = chosen[0]
    elif excess0 >= STRUCTURED:
        verdict = "unexplained"
    else:
        verdict = "none"
    axes = _affected_axes(design, units, chosen)
    return {
        "verdict": {"effect": verdict, "effects": chosen or [verdict], "axes": axes,
                    "classical_cv_power_over_noise": cv0, "remaining_excess_power_over_noise": remaining,
                    "structured_remainder": bool(chosen and remaining >= STRUCTURED)},
        "candidates": cands,
        "chosen": chosen,
    }


def _affected_axes(design: _Design, units: Sequence[tuple[int, NDArray[np.bool_]]], chosen: Sequence[str]) -> list[int]:
    if not chosen:
        return []
    _, base = _cv(design, units, [])
    _, aug = _cv(design, units, chosen)
    b = np.sum(base, axis=0)
    a = np.sum(aug, axis=0)
    rows = sum(design.rows)
    gain = (b - a) / rows
    return [i for i in range(len(b)) if gain[i] > 0.25 and (b[i] - a[i]) > 0.2 * max(b[i] - rows, 1e-12)]


def _heldout(design: _Design, units: Sequence[tuple[int, NDArray[np.bool_]]], records: Sequence[_Record],
             rec: Recording, chosen: Sequence[str], split_note: str | None, sigma: FloatArray) -> dict[str, Any]:
    """Held-out gap: each unit predicted by models fitted (and the effect chosen) without it."""
    n = rec.n_outputs
    before = np.zeros(n)
    after = np.zeros(n)
    rows = 0
    names: list[str] = []
    for u, (q, _) in enumerate(units):
        train = [v for v in range(len(units)) if v != u]
        sub_units = [units[v] for v in train]
        sub = design.subset(train)
        inner = _select(sub, sub_units, {c: True for c in CANDIDATES}) if len(train) > 1 else {"chosen": list(chosen)}
        pick = inner["chosen"]
        cols0 = _cols(design, [])
        b0 = _solve(design, train, cols0, False)
        e0 = _unit_error(design, u, b0, cols0, False)
        cols1 = _cols(design, pick)
        b1 = _solve(design, train, cols1, "drift" in pick)
        e1 = _unit_error(design, u, b1, cols1, "drift" in pick)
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


def _augmented(design: _Design, units: Sequence[tuple[int, NDArray[np.bool_]]], params: BoucWenParams,
               rec: Recording, chosen: Sequence[str]) -> tuple[BoucWenParams, list[dict[str, Any]]]:
    """The classical model re-adjusted with the chosen effects, fitted on every unit."""
    cols = _cols(design, chosen)
    beta = _solve(design, list(range(len(units))), cols, "drift" in chosen)
    n, k = params.shape
    mask = np.ones((4, n, k), dtype=bool)
    mask[2:, :, n:] = False
    stack = np.stack([params.D, params.A, params.B, params.Gamma])
    stack[mask] = stack[mask] + beta[: design.n_theta]
    new = BoucWenParams(D=stack[0], A=stack[1], B=stack[2], Gamma=stack[3], inputs=params.inputs,
                        outputs=params.outputs)
    coef = dict(zip(cols, beta))
    axes = _affected_axes(design, units, chosen)
    effects: list[dict[str, Any]] = []
    names = [rec.outputs[i] for i in axes]
    for cname in chosen:
        if cname == "drift" or not axes:
            if cname == "drift":
                effects.append({"type": "drift", "axes": names, "note": "record-specific nuisance, "
                                "fitted per record: not part of the predictive model"})
            continue
        vals = [float(coef[design.blocks[cname][i]]) for i in axes]
        if cname == "creep":
            effects.append({"type": "creep", "axes": names, "gain_per_decade": vals,
                            "time_constants_s": list(CREEP_TAUS_S)})
        elif cname == "asymmetry":
            effects.append({"type": "asymmetry", "axes": names, "even_fraction": vals})
        elif cname == "dynamics":
            modes = design.modes
            effects.append({"type": "dynamics", "axes": names, "mode_hz": [modes[i][0] for i in axes],
                            "damping": [modes[i][1] for i in axes], "amplifier_hz": 0.0,
                            "fitted_gain": vals})
    return new, effects
