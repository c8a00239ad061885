"""Which: the candidate effects as regressors, and the design of the variable-addition test.

Each candidate of :data:`CANDIDATES` is a small physical augmentation
whose regressors are the rig's effect of the same name at unit magnitude
(the effect classes of :mod:`mbwpipe.effects`, one definition of each form): ``creep`` (sum of first-order elements at
``CREEP_TAUS_S`` on (D U)_i), ``asymmetry`` (s_i ((D U)_i/s_i)^2, s_i the
axis's stroke at ``effects.REFERENCE_V``), ``dynamics`` (a bending mode per
axis; f0 and damping profiled over ``MODE_GRID_HZ`` x ``DAMPING_GRID``, then
refined), ``drift`` (a ramp and a settling per record, a record-specific
nuisance).  Beside them, the sensitivities of the classical model to its own
parameters, so that no candidate is credited for what a retuned classical
model absorbs.

The design holds, per held-out unit and output, the projected normal
equations of every column: G = X^T P X, b = X^T P y and c = y^T P y, with
the nuisance (an offset, plus drift terms in the drift variant) projected
out by P, every column scaled by the output's noise floor.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..effects import Asymmetry, Creep, Dynamics
from .._lsq import difference_columns, parallel_columns
from ..model import BoucWenParams, free_entries, simulate
from .records import FloatArray, Record, thin_slice

CANDIDATES = ("creep", "dynamics", "asymmetry", "drift")
REGRESSED = ("creep", "asymmetry", "dynamics")  # candidates with columns in the design (drift is a nuisance)
CREEP_TAUS_S = (0.1, 1.0, 10.0, 100.0)
MODE_GRID_HZ = tuple(float(f) for f in np.geomspace(300.0, 3000.0, 31))
DAMPING_GRID = (0.01, 0.02, 0.05, 0.1)
DAMPING_RANGE = (1e-3, 0.5)  # damping ratios the refinement may reach
MODE_NYQUIST_FRACTION = 0.45  # modes above this fraction of the sample rate give no column
DRIFT_SETTLING_S = 30.0  # time constant of the drift nuisance's settling term
FD_STEP = 1e-6  # relative central-difference step of the sensitivities
FD_FLOOR = (1e-3, 1e-3, 1e-5, 1e-5)  # absolute floor of the step for D, A (µm/V) and B, Gamma (1/V)
Unit = tuple[int, NDArray[np.bool_]]  # (record index, samples held out together)


_RNG = np.random.default_rng(0)  # the effects' signature; creep, asymmetry and a mode draw nothing


def _creep_columns(params: BoucWenParams, t: FloatArray, U: FloatArray) -> FloatArray:
    """Per output, the rig's creep form at unit gain (:class:`mbwpipe.effects.Creep`, taus ``CREEP_TAUS_S``)."""
    n = params.n_outputs
    unit = Creep(axes=tuple(range(n)), gain_per_decade=np.ones(n), time_constants_s=CREEP_TAUS_S, D=params.D)
    return unit.apply(t, U, np.zeros((t.size, n)), _RNG)


def _asym_columns(params: BoucWenParams, U: FloatArray) -> FloatArray:
    """Per output, the rig's asymmetry form at unit even fraction (:class:`mbwpipe.effects.Asymmetry`)."""
    n = params.n_outputs
    axes = tuple(i for i in range(n) if np.sum(np.abs(params.D[i])) > 0)  # an axis without gain has no even part
    unit = Asymmetry(axes=axes, even_fraction=np.ones(len(axes)), D=params.D)
    return unit.apply(np.zeros(U.shape[0]), U, np.zeros((U.shape[0], n)), _RNG)


def _mode_columns(Ym: FloatArray, t: FloatArray, f0: float, zeta: float) -> FloatArray:
    """Per output, what the rig's bending mode (:class:`mbwpipe.effects.Dynamics`) adds to the model's output."""
    dt = float(np.median(np.diff(t)))
    if f0 >= MODE_NYQUIST_FRACTION / dt:
        return np.zeros_like(Ym)
    n = Ym.shape[1]
    mode = Dynamics(axes=tuple(range(n)), mode_hz=np.full(n, f0), damping=np.full(n, zeta), amplifier_hz=0.0,
                    inputs=())
    return mode.apply(t, np.zeros((t.size, 0)), Ym, _RNG) - Ym


def sensitivities(params: BoucWenParams, U: FloatArray) -> FloatArray:
    """Sensitivities of the model's outputs to its free entries, by central differences.

    Parameters
    ----------
    params : BoucWenParams
        The model.
    U : ndarray, shape (N, k)
        Inputs, V.

    Returns
    -------
    ndarray, shape (N, n, p)
        dY/dtheta in µm per unit of each free entry (:func:`mbwpipe.model.free_entries`, in stacking order).
    """
    n, k = params.shape
    mask = free_entries(n, k)
    base = np.stack([params.D, params.A, params.B, params.Gamma])
    theta = base[mask]
    steps = FD_STEP * np.maximum(np.abs(theta), np.asarray(FD_FLOOR)[np.nonzero(mask)[0]])

    def outputs(th: FloatArray) -> FloatArray:
        st = base.copy()
        st[mask] = th
        return simulate(BoucWenParams(D=st[0], A=st[1], B=st[2], Gamma=st[3]), U).ravel()

    J = np.empty((U.shape[0] * n, theta.size), order="F")
    parallel_columns(difference_columns(outputs, theta, steps), J)  # the same column machinery as identify
    return J.reshape(U.shape[0], n, theta.size)


@dataclass(frozen=True)
class Design:
    """The projected normal equations of every unit and output (see the module docstring).

    Parameters
    ----------
    blocks : dict of str to list of int
        Columns of each regressed candidate (one per output), after the ``n_theta`` sensitivities.
    G : ndarray, shape (n_units, 2, n, P, P)
        X^T P X per unit, nuisance variant (0: offset, 1: offset and drift) and output.
    b : ndarray, shape (n_units, 2, n, P)
        X^T P y.
    c : ndarray, shape (n_units, 2, n)
        y^T P y.
    rows : tuple of int
        Samples of each unit.
    n_theta : int
        Number of classical sensitivities (the first columns).
    modes : tuple of (float, float)
        Per output, the mode (f0 in Hz, damping ratio) of the dynamics candidate.
    """

    blocks: dict[str, list[int]]
    G: FloatArray
    b: FloatArray
    c: FloatArray
    rows: tuple[int, ...]
    n_theta: int
    modes: tuple[tuple[float, float], ...]

    def subset(self, keep: Sequence[int]) -> Design:
        """The design restricted to some units (for the inner selection).

        Parameters
        ----------
        keep : sequence of int
            The units kept, in order.

        Returns
        -------
        Design
        """
        k = list(keep)
        return Design(self.blocks, self.G[k], self.b[k], self.c[k], tuple(self.rows[u] for u in k), self.n_theta,
                      self.modes)


def _nuisance(t: FloatArray, n: int, drift: bool) -> FloatArray:
    tt = t - t[0]
    cols = [np.ones_like(tt)]
    if drift:
        T = max(float(tt[-1]), 1e-9)
        cols += [tt / T, 1 - np.exp(-tt / DRIFT_SETTLING_S)]
    return np.column_stack(cols)


def _project(N: FloatArray, A: FloatArray) -> FloatArray:
    """A minus its least-squares fit on the columns of N (the nuisance projected out)."""
    coef, *_ = np.linalg.lstsq(N, A, rcond=None)
    return A - N @ coef


def build(records: Sequence[Record], units: Sequence[Unit], params: BoucWenParams, sigma: FloatArray) -> Design:
    """The design of the variable-addition test on the thinned samples of every record.

    Parameters
    ----------
    records : sequence of Record
        The records.
    units : sequence of (int, ndarray of bool)
        The held-out units: a record and its samples.
    params : BoucWenParams
        The classical model.
    sigma : ndarray, shape (n,)
        Noise floor per output, µm (the columns are scaled by it).

    Returns
    -------
    Design
    """
    n = params.n_outputs
    thin = [thin_slice(r) for r in records]
    jac = [sensitivities(params, np.ascontiguousarray(r.U[s])) for r, s in zip(records, thin)]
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

        res = minimize(lambda v: mode_sse(i, float(np.exp(v[0])), float(np.clip(np.exp(v[1]), *DAMPING_RANGE))),
                       x0=[np.log(f0), np.log(z)], method="Nelder-Mead",
                       options={"xatol": 1e-4, "fatol": 1e-12, "maxiter": 200})
        best_mode.append((float(np.exp(res.x[0])), float(np.clip(np.exp(res.x[1]), *DAMPING_RANGE))))
    for r, s in zip(records, thin):
        cols = np.zeros((r.t[s].size, n))
        if r.fast:
            for i, (f0, z) in enumerate(best_mode):
                cols[:, i] = _mode_columns(r.Ymodel[s][:, [i]], r.t[s], f0, z)[:, 0]
        extra["dynamics"].append(cols)
    ncol = p
    blocks: dict[str, list[int]] = {}
    for cand in REGRESSED:
        blocks[cand] = list(range(ncol, ncol + n))
        ncol += n
    G = np.zeros((len(units), 2, n, ncol, ncol))
    b = np.zeros((len(units), 2, n, ncol))
    c = np.zeros((len(units), 2, n))
    rows: list[int] = []
    for u, (q, mask) in enumerate(units):
        r, s = records[q], thin[q]
        m = mask[s]
        t = r.t[s][m]
        res = (r.Y[s] - r.Ymodel[s])[m]
        for drift in (False, True):
            N = _nuisance(t, n, drift)
            for i in range(n):
                X = np.zeros((t.size, ncol))
                X[:, :p] = jac[q][m, i, :]
                for cand in REGRESSED:
                    X[:, blocks[cand][i]] = extra[cand][q][m, i]
                X /= sigma[i]
                y = res[:, i] / sigma[i]
                Xp = _project(N, X)
                yp = _project(N, y[:, None])[:, 0]
                G[u, int(drift), i] = Xp.T @ Xp
                b[u, int(drift), i] = Xp.T @ yp
                c[u, int(drift), i] = float(yp @ yp)
        rows.append(int(m.sum()))
    return Design(blocks, G, b, c, tuple(rows), p, tuple(best_mode))
