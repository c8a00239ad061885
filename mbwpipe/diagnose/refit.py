"""How far, refitted: the augmented model fitted by nonlinear least squares on the fit records.

The linearised design (:mod:`.candidates`) chooses the effects and gives a
start; here the augmented model itself, the Bouc-Wen core (Eq. 4) and the
chosen effects in their forms (:mod:`mbwpipe.effects`), is refitted by
Levenberg-Marquardt on the residual of its simulation, every parameter at
once: the free entries of D, A, B and Gamma, the creep weights (non-negative),
the even fractions, the mode frequencies, dampings and weights and the
amplifier's bandwidth.  Per scored unit the nuisance (an offset, plus the
drift terms when drift is chosen) is projected out, as in the design.

The simulation runs on the samples the design uses (slow records thinned
to about ``records.SLOW_RATE_HZ``: the hysteresis is rate-independent,
creep filters use the true times, a mode above a thinned record's Nyquist
frequency is left out there as in :func:`mbwpipe.augmented.build_augmented`;
fast records at their full rate), the residual on at most
``RESIDUAL_ROWS`` of them per unit.

Jacobian columns are forward differences; a column of an effect acting on
the displacements re-runs only the effects on the core's cached output.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._arrays import mean_rate_hz
from .._lsq import LSQResult, levenberg_marquardt, parallel_columns
from ..augmented import build_augmented, effect_positions
from ..effects import apply_inputs, apply_outputs, output_stages
from ..model import BoucWenParams, free_entries, integration_steps, simulate, steps_exceed
from .candidates import DAMPING_RANGE, FD_FLOOR, MODE_HIGH_FRACTION, MODE_LOW_HZ, Unit, _nuisance
from .records import FloatArray, Record, thin_slice
from .selection import RIDGE

RESIDUAL_ROWS = 20_000  # scored samples per unit at most (a stride; the simulation runs on every sample)
FD_RELATIVE = 1e-6  # relative forward-difference step
EFFECT_FLOOR = 1e-2  # absolute floor of a linear effect parameter's step scale (creep weight, even fraction)
FULL_EVALS = 8  # residual evaluations of the refit on every unit, on a large problem ...
FULL_WORK = 6e7  # ... given by this budget of Jacobian entries (rows x parameters) ...
FULL_EVALS_MAX = 40  # ... and up to this many on small ones (a deterministic budget: no wall clock)
FOLD_EVALS = 6  # of each held-out fold's refit (the full refit's Jacobian kept), on a large problem ...
FOLD_WORK = 2e6  # ... given by this budget of residual rows per fold ...
FOLD_EVALS_MAX = 20  # ... and up to this many on small ones
FROZEN_MIN_STEP = 1.0 / 256  # the shortest fraction of a kept-Jacobian step tried
AMPLIFIER_HZ = (10.0, 1e7)  # bounds of the amplifier bandwidth, Hz
STEPS_PER_SAMPLE_CAP = 20  # a model is not simulated on a record where it needs more integration steps per
STEPS_GROWTH_CAP = 4  # sample than this, or than this many times the classical model's there (a step of the
#                       refit into hysteresis that saturates within a fraction of a volt is refused, not waited for)
_RNG = np.random.default_rng(0)  # the predictive effects draw nothing
# a step a refit tries and rejects may overflow or leave the integration cap (NaN): expected, not reported
# (np.errstate is per thread: it decorates what the pools' threads run)
_QUIET = np.errstate(over="ignore", invalid="ignore")


@dataclass(frozen=True)
class _Slot:
    """One effect parameter: ``tables[table][key]`` (at ``index`` when a list), on a log scale or not."""

    table: int
    key: str
    index: tuple[int, ...]
    log: bool
    core: bool  # it acts before or in the core (the amplifier): a column re-runs the core
    lower: float
    upper: float
    absent: float | None = None  # the start when the table has none (<= 0) of a log-scaled value; None: upper


def _slots(tables: Sequence[Mapping[str, Any]], rate_hz: float) -> list[_Slot]:
    out: list[_Slot] = []
    high = MODE_HIGH_FRACTION * rate_hz
    for ti, tab in enumerate(tables):
        kind = tab["type"]
        if kind == "creep":
            w = np.asarray(tab["weights"], dtype=np.float64)
            out += [_Slot(ti, "weights", (a, ell), False, False, 0.0, np.inf)
                    for a in range(w.shape[0]) for ell in range(w.shape[1])]
        elif kind == "asymmetry":
            out += [_Slot(ti, "even_fraction", (a,), False, False, -np.inf, np.inf)
                    for a in range(len(tab["even_fraction"]))]
        elif kind == "dynamics":
            pairs = [("mode_hz", "damping")] + ([("mode2_hz", "damping2")] if "mode2_hz" in tab else [])
            for a in range(len(tab["mode_hz"])):
                for fk, zk in pairs:
                    if float(tab[fk][a]) > 0 or fk == "mode2_hz":
                        out.append(_Slot(ti, fk, (a,), True, False, np.log(MODE_LOW_HZ), np.log(max(high, MODE_LOW_HZ))))
                        out.append(_Slot(ti, zk, (a,), True, False, *np.log(DAMPING_RANGE)))
                for wk in ("weight", "weight2"):
                    if wk in tab:
                        out.append(_Slot(ti, wk, (a,), False, False, 0.0, 1.0))
            if "mode2_hz" in tab:  # the lag of the two-mode form (starting at the upper bound when the linear fit has none)
                # a lag the linear fit did not find starts at the highest mode frequency, where its sensitivity
                # lives (at the upper bound of AMPLIFIER_HZ it has none: the refit could never find one)
                lo, up = np.log(AMPLIFIER_HZ)
                out.append(_Slot(ti, "amplifier_hz", (), True, True, float(lo), float(up), float(np.log(high))))
    return out


class Layout:
    """The parameter vector of an augmented model: free entries of (D, A, B, Gamma), then the effect slots.

    Parameters
    ----------
    params : BoucWenParams
        The core at the start.
    tables : sequence of mapping
        The predictive effects at the start (``[[effects]]`` tables; drift is not a model parameter).
    rate_hz : float
        The highest sample rate of the records (bounds the mode frequencies).
    """

    def __init__(self, params: BoucWenParams, tables: Sequence[Mapping[str, Any]], rate_hz: float) -> None:
        self.params = params
        self.tables = [copy.deepcopy(dict(t)) for t in tables if t["type"] != "drift"]
        self.mask = free_entries(*params.shape)
        self.n_theta = int(self.mask.sum())
        self.slots = _slots(self.tables, rate_hz)

    @property
    def size(self) -> int:
        """Length of the vector."""
        return self.n_theta + len(self.slots)

    def _value(self, s: _Slot) -> float:
        v = self.tables[s.table][s.key]
        for i in s.index:
            v = v[i]
        return float(v)

    def pack(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Start, lower and upper bounds, forward-difference steps (each of shape (size,))."""
        stack = np.stack([self.params.D, self.params.A, self.params.B, self.params.Gamma])
        theta = stack[self.mask]
        floor = np.asarray(FD_FLOOR)[np.nonzero(self.mask)[0]]
        x = [theta]
        lb = [np.full(self.n_theta, -np.inf)]
        ub = [np.full(self.n_theta, np.inf)]
        steps = [FD_RELATIVE * np.maximum(np.abs(theta), floor)]
        for s in self.slots:
            v = self._value(s)
            absent = s.upper if s.absent is None else s.absent
            xv = (np.log(v) if v > 0 else absent) if s.log else v
            xv = float(np.clip(xv, s.lower, s.upper))
            x.append(np.array([xv]))
            lb.append(np.array([s.lower]))
            ub.append(np.array([s.upper]))
            h = FD_RELATIVE * (1.0 if s.log else max(abs(xv), EFFECT_FLOOR))
            # a step that would leave the bounds goes the other way
            steps.append(np.array([-h if xv + h > s.upper else h]))
        return np.concatenate(x), np.concatenate(lb), np.concatenate(ub), np.concatenate(steps)

    def unpack(self, x: FloatArray) -> tuple[BoucWenParams, list[dict[str, Any]]]:
        """The core and the effect tables at ``x``.

        Parameters
        ----------
        x : ndarray, shape (size,)
            The parameter vector.

        Returns
        -------
        (BoucWenParams, list of dict)
            The core and fresh copies of the effect tables.
        """
        stack = np.stack([self.params.D, self.params.A, self.params.B, self.params.Gamma])
        stack[self.mask] = x[: self.n_theta]
        p = BoucWenParams(D=stack[0], A=stack[1], B=stack[2], Gamma=stack[3], inputs=self.params.inputs,
                          outputs=self.params.outputs)
        tables = copy.deepcopy(self.tables)
        for s, xv in zip(self.slots, x[self.n_theta:]):
            v = float(np.exp(xv)) if s.log else float(xv)
            if s.index:
                target = tables[s.table][s.key]
                for i in s.index[:-1]:
                    target = target[i]
                target[s.index[-1]] = v
            else:
                tables[s.table][s.key] = v
        return p, tables


def budgets(rows: int, size: int, work: float = 1.0) -> tuple[int, int]:
    """Residual evaluations of the full refit and of each held-out fold for a problem of ``rows`` scored
    residual entries and ``size`` parameters (more iterations where each costs little; deterministic).

    Parameters
    ----------
    rows, size : int
        Residual entries on every unit, parameters.
    work : float
        Integration steps per sample of the classical model (:attr:`Problem.work`): a simulation costs this
        many times more than one step per sample, and the budgets are that many times smaller (down to
        ``FULL_EVALS`` and ``FOLD_EVALS``).

    Returns
    -------
    (int, int)
        Budgets of the full refit and of each fold.
    """
    w = max(float(work), 1.0)
    full = int(np.clip(4 * FULL_WORK / max(rows * size * w, 1), FULL_EVALS, FULL_EVALS_MAX))
    fold = int(np.clip(FOLD_WORK / max(rows * w, 1), FOLD_EVALS, FOLD_EVALS_MAX))
    return full, fold


def modes_placed(tables: Sequence[Mapping[str, Any]], *, first: bool) -> list[dict[str, Any]]:
    """The tables with the dynamics first (the modes filter the hysteresis core only, the others act after
    them) or last (the modes filter the whole output), the others in their order.

    Parameters
    ----------
    tables : sequence of mapping
        Effect tables.
    first : bool
        Dynamics first, else last.

    Returns
    -------
    list of dict
    """
    dyn = [dict(t) for t in tables if t["type"] == "dynamics"]
    rest = [dict(t) for t in tables if t["type"] != "dynamics"]
    return dyn + rest if first else rest + dyn


def without_effects(tables: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The same tables (the same :class:`Layout` slots) with every effect's magnitude at zero.

    Creep weights, even fractions and the modes' shares become 0, the amplifier's bandwidth the upper bound
    of ``AMPLIFIER_HZ`` (no lag); mode frequencies and dampings are kept (they move once a share does).

    Parameters
    ----------
    tables : sequence of mapping
        Effect tables (as :func:`mbwpipe.diagnose.heldout.augmented` writes them).

    Returns
    -------
    list of dict
    """
    out = []
    for tab in tables:
        t = copy.deepcopy(dict(tab))
        if t["type"] == "creep":
            t["weights"] = [[0.0] * len(w) for w in t["weights"]]
        elif t["type"] == "asymmetry":
            t["even_fraction"] = [0.0] * len(t["even_fraction"])
        elif t["type"] == "dynamics":
            for key in ("weight", "weight2"):
                if key in t:
                    t[key] = [0.0] * len(t[key])
            if "mode2_hz" in t:
                t["amplifier_hz"] = AMPLIFIER_HZ[1]
        out.append(t)
    return out


def better_start(problem: Problem, units: Sequence[int], layouts: Sequence[Layout]) -> tuple[Layout, list[float]]:
    """Of the layouts (the same slots, other starts), the one whose start has the lowest cost on ``units``.

    The linear fit is a single Gauss-Newton step from the classical model: far from it (a large effect that
    the core's re-adjustment partly cancels), its start can be worse than the classical model itself.

    Parameters
    ----------
    problem : Problem
        The residual.
    units : sequence of int
        The fit units.
    layouts : sequence of Layout
        The candidate starts.

    Returns
    -------
    (Layout, list of float)
        The best start (the first of equals) and every start's cost (sum of squares; inf when not finite).
    """
    def cost(layout: Layout) -> float:
        r = problem.residual(*layout.unpack(layout.pack()[0]), units)
        c = float(r @ r)
        return c if np.isfinite(c) else np.inf

    costs = [cost(layout) for layout in layouts]
    return layouts[int(np.argmin(costs))], costs


@dataclass(frozen=True)
class _Record:
    t: FloatArray
    U: FloatArray
    Y: FloatArray
    rate_hz: float


class Problem:
    """The residual of augmented models on the units of a diagnosis.

    Parameters
    ----------
    records : sequence of Record
        The records.
    units : sequence of (int, ndarray of bool)
        The scored units (a record and its samples).
    sigma : ndarray, shape (n,)
        Noise floor per output, µm (the residual is scaled by it).
    drift : bool
        Project the drift terms out of every unit, beside its offset.
    core : BoucWenParams, optional
        The classical model: a model needing more than ``STEPS_GROWTH_CAP`` times its integration steps on a
        record (and more than ``STEPS_PER_SAMPLE_CAP`` per sample) is not simulated there, its output NaN (a
        refit's step rejected); without it only the per-sample cap holds.
    """

    def __init__(self, records: Sequence[Record], units: Sequence[Unit], sigma: FloatArray, drift: bool,
                 core: BoucWenParams | None = None) -> None:
        self.records: list[_Record] = []
        slices = [thin_slice(r) for r in records]
        for r, s in zip(records, slices):
            t = r.t[s]
            rate = mean_rate_hz(t)
            self.records.append(_Record(t, np.ascontiguousarray(r.U[s]), np.ascontiguousarray(r.Y[s]), rate))
        base = [max(r.t.size - 1, 1) for r in self.records]
        steps = [integration_steps(core, r.U) if core is not None else b for r, b in zip(self.records, base)]
        self._step_caps = [max(STEPS_PER_SAMPLE_CAP * b, STEPS_GROWTH_CAP * n) for b, n in zip(base, steps)]
        #: integration steps per sample of the classical model over the records (1.0: no step is cut)
        self.work = float(sum(steps)) / float(sum(base))
        # total variation of each record's voltages per input, V: a bound of its steps that is cheaper than
        # counting them (:func:`mbwpipe.model.steps_exceed`)
        self._variation = [np.sum(np.abs(np.diff(r.U, axis=0)), axis=0) for r in self.records]
        self.units = list(units)
        self.sigma = np.asarray(sigma, dtype=np.float64)
        self.rows: list[NDArray[np.int64]] = []
        self.bases: list[FloatArray] = []
        # per unit, its measured rows and the noise floors at their full shape (a division broadcast over a
        # short last axis runs row by row: the scoring was a fifth of a diagnosis)
        self._measured: list[FloatArray] = []
        self._floors: list[FloatArray] = []
        for q, mask in self.units:
            idx = np.flatnonzero(mask[slices[q]])
            idx = idx[:: max(1, int(np.ceil(idx.size / RESIDUAL_ROWS)))]
            self.rows.append(idx)
            Q, _ = np.linalg.qr(_nuisance(self.records[q].t[idx], drift))
            self.bases.append(Q)
            self._measured.append(self.records[q].Y.take(idx, axis=0))
            self._floors.append(np.ascontiguousarray(np.broadcast_to(self.sigma, (idx.size, self.sigma.size))))

    def entries(self, units: Sequence[int]) -> int:
        """Length of :meth:`residual` on ``units`` (scored rows times outputs).

        Parameters
        ----------
        units : sequence of int
            The scored units.

        Returns
        -------
        int
        """
        return sum(self.rows[u].size for u in units) * self.sigma.size

    @property
    def rate_hz(self) -> float:
        """The highest sample rate of the simulated records, Hz."""
        return max(r.rate_hz for r in self.records)

    def _effects(self, params: BoucWenParams, tables: Sequence[Mapping[str, Any]], q: int,
                 memo: dict[float, Any] | None) -> Any:
        """The augmented model's effects at record ``q``'s rate; ``memo`` keeps them per rate for one
        parameter vector (the effects are immutable: records of one rate share them)."""
        rate = self.records[q].rate_hz
        if memo is None:
            return build_augmented(params, tables, sample_rate_hz=rate)
        if rate not in memo:
            memo[rate] = build_augmented(params, tables, sample_rate_hz=rate)
        return memo[rate]

    def _core(self, params: BoucWenParams, tables: Sequence[Mapping[str, Any]], q: int,
              memo: dict[float, Any] | None = None) -> tuple[Any, FloatArray, FloatArray]:
        r = self.records[q]
        fx = self._effects(params, tables, q, memo)
        Uc = apply_inputs(fx, r.t, r.U, _RNG)
        variation = self._variation[q] if Uc is r.U else None
        if steps_exceed(params, Uc, self._step_caps[q], variation=variation):
            return fx, Uc, np.full((r.t.size, params.n_outputs), np.nan)
        return fx, Uc, simulate(params, Uc)

    @_QUIET
    def _scored(self, Y: FloatArray, u: int) -> FloatArray:
        """Unit ``u``'s residual (measured minus ``Y``, in noise floors) with its nuisance projected out."""
        res = np.subtract(self._measured[u], Y.take(self.rows[u], axis=0))
        np.divide(res, self._floors[u], out=res)
        Q = self.bases[u]
        c = Q.T @ res
        if Q.shape[1] == 1:  # the offset alone: an outer product, one column at a time (as exact as a product)
            for i in range(res.shape[1]):
                res[:, i] -= Q[:, 0] * c[0, i]
        else:
            res -= Q @ c
        return res.ravel()

    @_QUIET
    def simulate(self, params: BoucWenParams, tables: Sequence[Mapping[str, Any]], q: int, *,
                 memo: dict[float, Any] | None = None) -> FloatArray:
        """Output of the augmented model on record ``q``'s simulated samples.

        Parameters
        ----------
        params : BoucWenParams
            The core.
        tables : sequence of mapping
            The predictive effects.
        q : int
            The record.
        memo : dict, optional
            The effects built for these parameters, per sample rate (filled here; share it between the records
            of one parameter vector).

        Returns
        -------
        ndarray, shape (N, n)
            Displacements, µm.
        """
        fx, Uc, Yc = self._core(params, tables, q, memo)
        return apply_outputs(fx, self.records[q].t, Uc, Yc, _RNG)

    @_QUIET
    def chain(self, fx: Sequence[Any], q: int, Uc: FloatArray, Yc: FloatArray) -> list[FloatArray]:
        """Record ``q``'s displacements after each effect on them: ``[Yc, after the first, ..., after all]``.

        Parameters
        ----------
        fx : sequence of Effect
            The effects (:func:`~mbwpipe.augmented.build_augmented`).
        q : int
            The record.
        Uc : ndarray, shape (N, k)
            The voltages at the core, V.
        Yc : ndarray, shape (N, n)
            The core's displacements, µm.

        Returns
        -------
        list of ndarray
            ``len(fx) + 1`` arrays, µm; the last is :meth:`simulate`'s output.
        """
        return output_stages(fx, self.records[q].t, Uc, Yc, _RNG)

    @_QUIET
    def resume(self, fx: Sequence[Any], q: int, Uc: FloatArray, Y: FloatArray, start: int) -> FloatArray:
        """The displacements of record ``q`` from ``Y``, the output of the effects before ``start`` (the chain
        run from there: the effects before it unchanged, the same numbers as :meth:`simulate`).

        Parameters
        ----------
        fx : sequence of Effect
            The effects.
        q : int
            The record.
        Uc : ndarray, shape (N, k)
            The voltages at the core, V.
        Y : ndarray, shape (N, n)
            The displacements after ``fx[:start]``, µm.
        start : int
            The first effect to run.

        Returns
        -------
        ndarray, shape (N, n)
            µm.
        """
        return apply_outputs(fx[start:], self.records[q].t, Uc, Y, _RNG)

    def residual(self, params: BoucWenParams, tables: Sequence[Mapping[str, Any]], units: Sequence[int]
                 ) -> FloatArray:
        """The stacked projected residual (measured minus model, in noise floors) of ``units``.

        Parameters
        ----------
        params : BoucWenParams
            The core.
        tables : sequence of mapping
            The predictive effects.
        units : sequence of int
            The scored units, in the order of the stacking.

        Returns
        -------
        ndarray, shape (m,)
            Per unit its rows times outputs, row-major.
        """
        sims: dict[int, FloatArray] = {}
        memo: dict[float, Any] = {}
        parts = []
        for u in units:
            q = self.units[u][0]
            if q not in sims:
                sims[q] = self.simulate(params, tables, q, memo=memo)
            parts.append(self._scored(sims[q], u))
        return np.concatenate(parts)

    def unit_errors(self, params: BoucWenParams, tables: Sequence[Mapping[str, Any]], u: int) -> FloatArray:
        """Per output, the sum of squares of unit ``u``'s projected residual.

        Parameters
        ----------
        params : BoucWenParams
            The core.
        tables : sequence of mapping
            The predictive effects.
        u : int
            The unit.

        Returns
        -------
        ndarray, shape (n,)
            In noise floors squared.
        """
        r = self.residual(params, tables, [u]).reshape(-1, self.sigma.size)
        return np.sum(r**2, axis=0)

    def jacobian(self, layout: Layout, x: FloatArray, f0: FloatArray, steps: FloatArray, units: Sequence[int]
                 ) -> FloatArray:
        """Forward-difference Jacobian of :meth:`residual` at ``x``.

        Parameters
        ----------
        layout : Layout
            The parameters.
        x : ndarray, shape (size,)
            The point.
        f0 : ndarray, shape (m,)
            The residual at ``x``.
        steps : ndarray, shape (size,)
            Signed steps (:meth:`Layout.pack`).
        units : sequence of int
            The scored units.

        Returns
        -------
        ndarray, shape (m, size)
        """
        params, tables = layout.unpack(x)
        records = sorted({self.units[u][0] for u in units})
        memo: dict[float, Any] = {}
        cached = {q: self._core(params, tables, q, memo) for q in records}
        # per record the output after each effect: a column of an effect on the displacements re-runs the
        # chain from that effect on (those before it are unchanged)
        chains = {q: self.chain(cached[q][0], q, cached[q][1], cached[q][2]) for q in records}
        positions = effect_positions(layout.tables)

        _, lb, ub, _ = layout.pack()
        # a step that would leave the bounds (the point may have reached one) goes the other way
        signed = np.where((x + steps > ub) | (x + steps < lb), -steps, steps)

        def column(c: int) -> FloatArray:
            xc = x.copy()
            xc[c] += signed[c]
            p, tabs = layout.unpack(xc)
            at: dict[float, Any] = {}
            if c < layout.n_theta or layout.slots[c - layout.n_theta].core:
                sims = {q: self.simulate(p, tabs, q, memo=at) for q in records}
            else:
                e = positions[layout.slots[c - layout.n_theta].table]
                sims = {}
                for q in records:
                    start = len(chains[q]) - 1 if e is None else e  # an effect not built changes nothing
                    sims[q] = self.resume(self._effects(p, tabs, q, at), q, cached[q][1], chains[q][start], start)
            col = (np.concatenate([self._scored(sims[self.units[u][0]], u) for u in units]) - f0) / signed[c]
            # a step over the integration cap (the point at its edge): no information in that direction
            return col if np.all(np.isfinite(col)) else np.zeros_like(col)

        J = np.empty((f0.size, x.size), order="F")
        cols = [(lambda c=c: column(c)) for c in range(x.size)]
        return parallel_columns(cols, J)


@dataclass(frozen=True)
class Refit:
    """A refitted augmented model.

    Parameters
    ----------
    params : BoucWenParams
        The core.
    tables : list of dict
        The predictive effects.
    x : ndarray
        The parameter vector (:class:`Layout`).
    result : LSQResult
        The solver's report (its ``jac`` the last Jacobian).
    """

    params: BoucWenParams
    tables: list[dict[str, Any]]
    x: FloatArray
    result: LSQResult


@_QUIET
def refit_model(problem: Problem, layout: Layout, units: Sequence[int], *, max_nfev: int = FULL_EVALS,
          jacobian: FloatArray | None = None) -> Refit:
    """Refit ``layout``'s model on ``units`` by Levenberg-Marquardt from its start.

    Parameters
    ----------
    problem : Problem
        The residual.
    layout : Layout
        The parameters and their start.
    units : sequence of int
        The fit units.
    max_nfev : int
        Budget of residual evaluations.
    jacobian : ndarray, optional
        A Jacobian to keep throughout (rows of ``units``, columns of ``layout``): each step is then a
        Gauss-Newton step with it on the true residual (accepted only when the cost falls).

    Returns
    -------
    Refit
    """
    x0, lb, ub, steps = layout.pack()

    def fun(x: FloatArray) -> FloatArray:
        return problem.residual(*layout.unpack(x), units)

    def jac(x: FloatArray, f: FloatArray) -> FloatArray:
        if jacobian is not None:
            return jacobian
        return problem.jacobian(layout, x, f, steps, units)

    res = levenberg_marquardt(fun, jac, x0, lb, ub, max_nfev=max_nfev, tol=1e-6)
    params, tables = layout.unpack(res.x)
    return Refit(params, tables, res.x, res)


@dataclass(frozen=True)
class KeptJacobian:
    """A Jacobian split by unit, with each unit's normal matrix, to be kept over refits on subsets of its units.

    Parameters
    ----------
    blocks : dict of int to ndarray
        Per unit, its rows of the Jacobian, shape (m_u, p).
    normals : dict of int to ndarray
        Per unit, ``blocks[u].T @ blocks[u]``, shape (p, p).
    """

    blocks: dict[int, FloatArray]
    normals: dict[int, FloatArray]

    @classmethod
    def split(cls, problem: Problem, units: Sequence[int], J: FloatArray) -> KeptJacobian:
        """Split a Jacobian of ``problem.residual`` by unit.

        Parameters
        ----------
        problem : Problem
            The residual.
        units : sequence of int
            The units of ``J``'s rows, in that order.
        J : ndarray, shape (m, p)
            The Jacobian.

        Returns
        -------
        KeptJacobian
        """
        n = problem.sigma.size
        blocks, normals, start = {}, {}, 0
        for u in units:
            stop = start + problem.rows[u].size * n
            blocks[u] = J[start:stop]
            normals[u] = blocks[u].T @ blocks[u]
            start = stop
        return cls(blocks, normals)


@_QUIET
def refit_frozen(problem: Problem, layout: Layout, units: Sequence[int], kept: KeptJacobian, *,
                 max_nfev: int = FOLD_EVALS) -> Refit:
    """Refit ``layout``'s model on ``units`` by Gauss-Newton steps with a kept Jacobian, on the true residual.

    Each step solves the scaled normal equations of the kept Jacobian (factorised once, scaled to a unit diagonal
    and ridged by ``selection.RIDGE`` as the linear design) for the current residual and is shortened (by 4, down to ``FROZEN_MIN_STEP``) until the cost falls; at most ``max_nfev``
    residual evaluations.

    Parameters
    ----------
    problem : Problem
        The residual.
    layout : Layout
        The parameters and their start.
    units : sequence of int
        The fit units.
    kept : KeptJacobian
        The Jacobian, with a block for every unit of ``units`` (columns of ``layout``).
    max_nfev : int
        Budget of residual evaluations.

    Returns
    -------
    Refit
    """
    x, lb, ub, _ = layout.pack()
    n = problem.sigma.size
    sizes = [problem.rows[u].size * n for u in units]
    bounds = np.cumsum([0, *sizes])

    def fun(v: FloatArray) -> FloatArray:
        return problem.residual(*layout.unpack(v), units)

    def gradient(r: FloatArray) -> FloatArray:
        return np.sum([kept.blocks[u].T @ r[bounds[i]:bounds[i + 1]] for i, u in enumerate(units)], axis=0)

    A = np.sum([kept.normals[u] for u in units], axis=0)
    d = np.sqrt(np.maximum(np.diag(A), 1e-300))
    As = A / np.outer(d, d)
    w, V = np.linalg.eigh(As)
    inv_w = 1.0 / (np.maximum(w, 0.0) + RIDGE)  # ridged as the linear design: directions the fit units barely
    #                                              determine take only a short step
    r = fun(x)
    cost = float(r @ r)
    nfev, steps, accepted = 1, 0, True
    while nfev < max_nfev:
        step = -(V @ ((V.T @ (gradient(r) / d)) * inv_w)) / d
        alpha, accepted = 1.0, False
        while nfev < max_nfev and alpha >= FROZEN_MIN_STEP:
            x_new = np.clip(x + alpha * step, lb, ub)
            r_new = fun(x_new)
            nfev += 1
            c_new = float(r_new @ r_new)
            if np.isfinite(c_new) and c_new < cost:
                x, r, cost, accepted = x_new, r_new, c_new, True
                break
            alpha /= 4
        if not accepted:
            break
        steps += 1
    params, tables = layout.unpack(x)
    result = LSQResult(x=x, fun=r, cost=0.5 * cost, nfev=nfev, njev=0, converged=not accepted,
                       message=f"{steps} Gauss-Newton steps with the kept Jacobian", seconds=0.0, jac=None)
    return Refit(params, tables, x, result)
