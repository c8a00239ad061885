"""identify: multivariable Bouc-Wen parameters from a recording (paper Sec. IV).

Procedure
---------
1. *Direct transfers* (Eq. 10): for each input j < min(n, k), the SISO model
   ``y_j = D_jj U_j - h_j`` is fitted on the experiments that move U_j
   alone, at their largest amplitude (the external loop, as in Sec. VI-B-2).
   The start comes from an equation-error fit (the state equation is linear
   in A, B, Gamma once D is fixed, and D is scanned), refined by output-error
   nonlinear least squares on the simulated output.
2. *Coupling transfers* (Eq. 13): with U_j alone, ``h_i`` (i != j) does not
   feed back on itself, so ``y_i = (D_ij - A_ij) U_j + B_ij phi_B + Gamma_ij
   phi_G`` with ``phi_B = int |dU_j| h_j`` and ``phi_G = int dU_j |h_j|``
   computed from the identified direct state: a *linear* least-squares
   problem.  Only ``D_ij - A_ij`` is determined; the split follows the
   documented convention :data:`SPLIT_CONVENTION`.
3. *Joint refinement*: when experiments move several inputs at once (or when
   there are no one-input experiments), all parameters are fitted together
   by output-error least squares on every experiment, from the staged
   estimate.  Simultaneous motion of inputs i and j makes ``h_i`` feed back
   through ``B_ii |dU_i|``, which separates D_ij from A_ij.

What the data determine is checked numerically: the Jacobian of the
weighted output error with respect to all parameters is column-normalised
and its singular values give the rank; null directions are reported by name
(e.g. ``D[x,y] + A[x,y]``: only ``D[x,y] - A[x,y]`` is known).

Residuals are weighted by the inverse range of each output, so an axis with
6 µm of stroke counts as much as one with 55 µm.  A constant sensor offset
per experiment and output is treated as a nuisance (projected out) unless
``offsets=False``.  Fitting runs on path-decimated data
(:func:`mbwpipe.paths.decimate_path`); the fit quality is reported on every
sample.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._kernels import path_kernel
from ._lsq import LMResult, levenberg_marquardt
from .errors import IdentificationError, InputError
from .formats.recording import Experiment, Recording, excited_inputs
from .model import BoucWenParams, simulate, simulate_state
from .paths import decimate_path, external_loops

FloatArray = NDArray[np.float64]

#: Convention for the undetermined split of D_ij - A_ij (i != j) when only
#: one-input-at-a-time data exist: the coupling carries the same share of
#: hysteretic gain as the direct transfer of its input, A_ij / D_ij =
#: A_jj / D_jj.  This is exact for a coupling caused by a misaligned sensor
#: or electrode (the coupled output is a scaled copy of the direct one); for
#: inputs without direct hysteresis (j >= n) A_ij = 0.
SPLIT_CONVENTION = "proportional: A_ij / D_ij = A_jj / D_jj for i != j (A_ij = 0 where j has no direct transfer)"
METHODS = ("auto", "staged", "joint")
NULL_RTOL = 1e-6  # singular value ratio under which a direction counts as undetermined
RTOL = 1e-8  # relative cost decrease under which a fit has converged


@dataclass(frozen=True)
class IdentifyOptions:
    """Settings of :func:`identify`.

    Parameters
    ----------
    method : {"auto", "staged", "joint"}
        ``auto``: staged, then a joint refinement if any experiment moves
        several inputs; ``staged``: the paper's procedure only; ``joint``:
        staged start (if possible), then a joint fit on all experiments.
    experiments : tuple of str, optional
        Names of the experiments to use (default all).
    decimate_v : float
        Path step of the decimation used for fitting, V (0: no decimation).
    offsets : bool
        Treat a constant offset per experiment and output as nuisance.
    max_nfev : int
        Evaluation budget of each nonlinear least-squares problem.
    """

    method: str = "auto"
    experiments: tuple[str, ...] | None = None
    decimate_v: float = 2.0
    offsets: bool = True
    max_nfev: int = 2000

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise InputError(f"method must be one of {', '.join(METHODS)}, got {self.method!r}")
        if not (self.decimate_v >= 0 and np.isfinite(self.decimate_v)):
            raise InputError("decimate_v must be >= 0 V")
        if self.max_nfev < 10:
            raise InputError("max_nfev must be at least 10")


@dataclass(frozen=True)
class IdentifyResult:
    """Identified parameters and their diagnostics (all JSON-serialisable but ``params``)."""

    params: BoucWenParams
    fit: dict[str, Any]
    identifiability: dict[str, Any]
    stages: list[dict[str, Any]] = field(default_factory=list)


# --------------------------------------------------------------------------
# data preparation
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class _Data:
    name: str
    U: FloatArray  # decimated (M, k)
    Y: FloatArray  # decimated (M, n)
    excited: tuple[int, ...]
    full: Experiment


def _prepare(rec: Recording, opts: IdentifyOptions) -> list[_Data]:
    exps = rec.experiments
    if opts.experiments is not None:
        names = set(opts.experiments)
        unknown = names - {e.name for e in exps}
        if unknown:
            raise InputError(f"no experiment(s) {', '.join(sorted(unknown))} in the recording")
        exps = tuple(e for e in exps if e.name in names)
    out = []
    for e in exps:
        moved = excited_inputs(e.U, rec.inputs)
        if not moved:
            continue
        idx = decimate_path(e.U, step_v=opts.decimate_v)
        out.append(_Data(e.name, e.U[idx], e.Y[idx], tuple(rec.inputs.index(m) for m in moved), e))
    if not out:
        raise IdentificationError("no experiment moves any input: nothing to identify from")
    return out


def _largest(data: Sequence[_Data], j: int) -> list[_Data]:
    """One-input experiments on input j at (within 10 % of) their largest amplitude: the external loops."""
    return external_loops([d for d in data if d.excited == (j,)], j, lambda d: (d.full.t, d.full.U))


def _fit_set(data: Sequence[_Data]) -> list[_Data]:
    """Experiments a fit uses: the external loop of each input and every multi-input experiment.

    Smaller one-input loops (the paper's internal loops, Fig. 8) are kept
    for validation, as in the paper.
    """
    chosen = {d.name for j in {d.excited[0] for d in data if len(d.excited) == 1} for d in _largest(data, j)}
    chosen |= {d.name for d in data if len(d.excited) > 1}
    return [d for d in data if d.name in chosen]


def _output_scales(data: Sequence[_Data], n: int) -> FloatArray:
    ptp = np.zeros(n)
    for d in data:
        ptp = np.maximum(ptp, np.ptp(d.full.Y, axis=0))
    if np.any(ptp <= 0):
        ptp = np.where(ptp > 0, ptp, 1.0)
    return ptp


# --------------------------------------------------------------------------
# parameter vector
# --------------------------------------------------------------------------

_FIELDS = ("D", "A", "B", "Gamma")


@dataclass(frozen=True)
class _Layout:
    """Which entries of (D, A, B, Gamma) are free, and their names."""

    n: int
    k: int
    mask: NDArray[np.bool_]  # (4, n, k)

    @classmethod
    def full(cls, n: int, k: int) -> _Layout:
        mask = np.ones((4, n, k), dtype=bool)
        # columns j >= n of B and Gamma multiply the zero padding of h^ (Sec. III)
        mask[2:, :, n:] = False
        return cls(n, k, mask)

    def names(self, inputs: Sequence[str], outputs: Sequence[str]) -> list[str]:
        out = []
        for f, i, j in zip(*np.nonzero(self.mask)):
            out.append(f"{_FIELDS[f]}[{outputs[i]},{inputs[j]}]")
        return out

    def pack(self, p: BoucWenParams) -> FloatArray:
        stack = np.stack([p.D, p.A, p.B, p.Gamma])
        return stack[self.mask].copy()

    def unpack(self, theta: FloatArray, base: BoucWenParams) -> BoucWenParams:
        stack = np.stack([base.D, base.A, base.B, base.Gamma])
        stack[self.mask] = theta
        return BoucWenParams(D=stack[0], A=stack[1], B=stack[2], Gamma=stack[3],
                             inputs=base.inputs, outputs=base.outputs)


def _zeros(rec: Recording) -> BoucWenParams:
    z = np.zeros((rec.n_outputs, rec.n_inputs))
    return BoucWenParams(D=z, A=z, B=z, Gamma=z, inputs=rec.inputs, outputs=rec.outputs)


# --------------------------------------------------------------------------
# residuals
# --------------------------------------------------------------------------

_PENALTY = 1e3  # residual of a diverged simulation (weighted units)


def _residual(params: BoucWenParams, data: Sequence[_Data], w: FloatArray, offsets: bool) -> FloatArray:
    """Weighted output error on the (decimated) experiments, flattened; offsets projected out."""
    kernel = path_kernel(params.n_outputs, params.n_inputs)
    h0 = np.zeros(params.n_outputs)
    parts = []
    Hdummy = np.empty((1, params.n_outputs))
    for d in data:
        Ysim = np.empty_like(d.Y)
        kernel(params.D, params.A, params.B, params.Gamma, d.U, h0, Hdummy, Ysim)
        r = d.Y - Ysim
        r /= w
        if offsets:
            r -= r.mean(axis=0)
        parts.append(r.ravel())
    out = np.concatenate(parts)
    if not np.all(np.isfinite(out)):
        out = np.full_like(out, _PENALTY)
    return out


def _typical(layout_fields: NDArray[np.int64], theta: FloatArray) -> FloatArray:
    """Magnitudes for finite differences: D, A entries >= 1e-4 µm/V, B, Gamma >= 1e-6 1/V."""
    floor = np.where(layout_fields < 2, 1e-4, 1e-6)
    return np.maximum(np.abs(theta), floor)


def _fit(fun: Callable[[FloatArray], FloatArray], x0: FloatArray, fields: NDArray[np.int64],
         max_nfev: int) -> LMResult:
    n_iter = max(3, max_nfev // (x0.size + 2))
    return levenberg_marquardt(fun, x0, typical=_typical(fields, x0), max_iter=n_iter, rtol=RTOL)


# --------------------------------------------------------------------------
# stage 1: direct transfers (Eq. 10)
# --------------------------------------------------------------------------


def _siso(theta: FloatArray, ins: str, outs: str) -> BoucWenParams:
    D, A, B, G = theta
    return BoucWenParams(D=np.array([[D]]), A=np.array([[A]]), B=np.array([[B]]), Gamma=np.array([[G]]),
                         inputs=(ins,), outputs=(outs,))


def _equation_error_start(u: FloatArray, y: FloatArray) -> FloatArray:
    """Start for (D, A, B, Gamma) of a SISO loop from the linear state equation.

    For fixed D, ``h = D u - y`` and per path step ``dh = A du - B |du| h - Gamma du |h|``
    is linear in (A, B, Gamma); D is scanned around the mean slope.
    """
    idx = decimate_path(u[:, None], step_v=max(2.0, 0.01 * float(np.ptp(u))))
    uu, yy = u[idx], y[idx]
    du = np.diff(uu)
    slope = float(np.polyfit(uu, yy, 1)[0])
    if slope == 0 or len(du) < 4:
        raise IdentificationError("direct transfer without response: the output does not follow the input")
    best: tuple[float, FloatArray] | None = None
    for factor in np.geomspace(1.02, 6.0, 80):
        D = slope * factor
        h = D * uu - yy
        hm = 0.5 * (h[1:] + h[:-1])
        X = np.column_stack([du, -np.abs(du) * hm, -du * np.abs(hm)])
        dh = np.diff(h)
        coef, *_ = np.linalg.lstsq(X, dh, rcond=None)
        cost = float(np.sum((X @ coef - dh) ** 2))
        if best is None or cost < best[0]:
            best = (cost, np.array([D, *coef]))
    assert best is not None
    return best[1]


def _fit_direct(j: int, data: Sequence[_Data], rec: Recording, opts: IdentifyOptions,
                scale: float) -> tuple[FloatArray, dict[str, Any]]:
    used = _largest(data, j)
    u = np.concatenate([d.U[:, j] for d in used])
    y = np.concatenate([d.Y[:, j] for d in used])
    ins, outs = rec.inputs[j], rec.outputs[j]
    try:
        start = _equation_error_start(used[0].U[:, j], used[0].Y[:, j])
    except np.linalg.LinAlgError:
        start = np.array([1.0, 0.3, 0.01, 0.0]) * np.polyfit(u, y, 1)[0]
    sisodata = [_Data(d.name, d.U[:, [j]], d.Y[:, [j]], (0,), d.full) for d in used]
    w = np.array([scale])
    tried = []
    best = None
    for attempt, x0 in enumerate((start, start * np.array([1.0, 1.0, 0.5, 0.0]), start * np.array([1.3, 1.6, 1.0, 0.5]))):
        fun = lambda th: _residual(_siso(th, ins, outs), sisodata, w, opts.offsets)
        res = _fit(fun, np.asarray(x0, dtype=float), np.arange(4), opts.max_nfev)
        rms = float(np.sqrt(np.mean(res.fun**2))) * scale
        tried.append({"start": [float(v) for v in x0], "converged": res.converged, "rms_um": rms})
        if res.converged and np.all(np.isfinite(res.x)) and rms < 0.5 * _PENALTY * scale and \
                (best is None or res.cost < best.cost):
            best = res
        if best is not None and rms < 0.05 * scale:
            break
    if best is None:
        raise IdentificationError(
            f"direct transfer {outs}<-{ins} did not converge; tried {len(tried)} starts "
            f"(equation-error start and two perturbations); none reached a finite converged fit"
        )
    info = {"stage": f"direct {outs}<-{ins}", "experiments": [d.name for d in used], "nfev": int(best.nfev),
            "iterations": int(best.n_iter), "message": best.message, "attempts": tried}
    return best.x, info


# --------------------------------------------------------------------------
# stage 2: coupling transfers (Eq. 13)
# --------------------------------------------------------------------------


def _coupling_regressors(theta_jj: FloatArray | None, u: FloatArray) -> FloatArray:
    """Columns ``[U_j, phi_B, phi_G]`` (or ``[U_j]`` without direct state) along ``u``."""
    if theta_jj is None:
        return u[:, None]
    D, A, B, G = theta_jj
    p = BoucWenParams(D=np.array([[D], [0.0], [0.0]]), A=np.array([[A], [0.0], [0.0]]),
                      B=np.array([[B], [1.0], [0.0]]), Gamma=np.array([[G], [0.0], [1.0]]))
    H = simulate_state(p, u[:, None])
    return np.column_stack([u, -H[:, 1], -H[:, 2]])


def _fit_couplings(j: int, theta_jj: FloatArray | None, data: Sequence[_Data], rec: Recording,
                   opts: IdentifyOptions) -> tuple[dict[int, FloatArray], dict[str, Any]]:
    used = _largest(data, j)
    blocks = [(_coupling_regressors(theta_jj, d.full.U[:, j]), d.full.Y) for d in used]
    out: dict[int, FloatArray] = {}
    for i in range(rec.n_outputs):
        if i == j and theta_jj is not None:
            continue
        Xs, ys = [], []
        for X, Y in blocks:
            y = Y[:, i]
            if opts.offsets:
                X = X - X.mean(axis=0)
                y = y - y.mean()
            Xs.append(X)
            ys.append(y)
        X = np.vstack(Xs)
        yv = np.concatenate(ys)
        coef, *_ = np.linalg.lstsq(X, yv, rcond=None)
        out[i] = np.asarray(coef, dtype=np.float64)
    return out, {"stage": f"couplings <-{rec.inputs[j]}", "experiments": [d.name for d in used], "method": "linear least squares"}


def _split(c: float, theta_jj: FloatArray | None) -> tuple[float, float]:
    """(D_ij, A_ij) with D_ij - A_ij = c under :data:`SPLIT_CONVENTION`."""
    if theta_jj is None or theta_jj[0] == 0:
        return c, 0.0
    rho = theta_jj[1] / theta_jj[0]
    if not np.isfinite(rho) or abs(1.0 - rho) < 0.05:
        return c, 0.0
    D = c / (1.0 - rho)
    return D, rho * D


def _staged(data: Sequence[_Data], rec: Recording, opts: IdentifyOptions, scales: FloatArray,
            stages: list[dict[str, Any]]) -> tuple[BoucWenParams, set[int]]:
    n, k = rec.n_outputs, rec.n_inputs
    m = min(n, k)
    D, A, B, G = (np.zeros((n, k)) for _ in range(4))
    covered: set[int] = set()
    for j in range(k):
        if not any(d.excited == (j,) for d in data):
            continue
        covered.add(j)
        theta_jj = None
        if j < m:
            theta_jj, info = _fit_direct(j, data, rec, opts, float(scales[j]))
            D[j, j], A[j, j], B[j, j], G[j, j] = theta_jj
            stages.append(info)
        coefs, info = _fit_couplings(j, theta_jj, data, rec, opts)
        stages.append(info)
        for i, coef in coefs.items():
            D[i, j], A[i, j] = _split(float(coef[0]), theta_jj)
            if theta_jj is not None:
                B[i, j], G[i, j] = coef[1], coef[2]
    return BoucWenParams(D=D, A=A, B=B, Gamma=G, inputs=rec.inputs, outputs=rec.outputs), covered


# --------------------------------------------------------------------------
# stage 3: joint fit
# --------------------------------------------------------------------------


def _linear_start(data: Sequence[_Data], rec: Recording) -> BoucWenParams:
    """A start without one-input experiments: D from a linear fit, mild hysteresis."""
    U = np.vstack([d.U for d in data])
    Y = np.vstack([d.Y for d in data])
    X = np.column_stack([U, np.ones(len(U))])
    coef, *_ = np.linalg.lstsq(X, Y, rcond=None)
    Dl = np.asarray(coef[:-1].T, dtype=np.float64)
    n, k = Dl.shape
    D = 1.5 * Dl
    A = 0.5 * Dl
    B = np.zeros((n, k))
    urange = np.maximum(np.ptp(U, axis=0), 1.0)
    for i in range(min(n, k)):
        B[i, i] = 2.0 / urange[i]
    return BoucWenParams(D=D, A=A, B=B, Gamma=np.zeros((n, k)), inputs=rec.inputs, outputs=rec.outputs)


def _fit_joint(start: BoucWenParams, data: Sequence[_Data], opts: IdentifyOptions, w: FloatArray,
               stages: list[dict[str, Any]]) -> tuple[BoucWenParams, FloatArray]:
    layout = _Layout.full(*start.shape)
    fun = lambda th: _residual(layout.unpack(th, start), data, w, opts.offsets)
    fields = np.nonzero(layout.mask)[0]
    res = _fit(fun, layout.pack(start), fields, opts.max_nfev)
    if not res.converged or not np.all(np.isfinite(res.x)) or np.all(res.fun == _PENALTY):
        raise IdentificationError(
            f"joint fit of all {layout.mask.sum()} parameters did not converge ({res.message}); "
            f"tried Levenberg-Marquardt from the {'staged' if stages else 'linear'} estimate "
            f"with {res.nfev} evaluations; try --method staged or a larger --max-nfev"
        )
    stages.append({"stage": "joint", "experiments": [d.name for d in data], "nfev": int(res.nfev),
                   "iterations": int(res.n_iter), "message": res.message})
    return layout.unpack(res.x, start), res.jac


# --------------------------------------------------------------------------
# identifiability
# --------------------------------------------------------------------------


def _jacobian(params: BoucWenParams, layout: _Layout, data: Sequence[_Data], w: FloatArray,
              offsets: bool) -> FloatArray:
    theta = layout.pack(params)
    f0 = _residual(params, data, w, offsets)
    J = np.empty((f0.size, theta.size))
    for c in range(theta.size):
        step = 1e-6 * max(abs(theta[c]), 1e-3 if c < 2 * layout.n * layout.k else 1e-5)
        th = theta.copy()
        th[c] += step
        fp = _residual(layout.unpack(th, params), data, w, offsets)
        th[c] -= 2 * step
        fm = _residual(layout.unpack(th, params), data, w, offsets)
        J[:, c] = (fp - fm) / (2 * step)
    return J


def _sparse_basis(N: FloatArray) -> list[FloatArray]:
    """A sparse basis of the row space of ``N`` (reduced row echelon form), rows scaled to max 1."""
    M = np.array(N, dtype=float)
    rows, cols = M.shape
    r = 0
    for c in range(cols):
        if r == rows:
            break
        piv = r + int(np.argmax(np.abs(M[r:, c])))
        if abs(M[piv, c]) < 1e-8 * np.abs(M).max(initial=1.0):
            continue
        M[[r, piv]] = M[[piv, r]]
        M[r] /= M[r, c]
        for q in range(rows):
            if q != r:
                M[q] -= M[q, c] * M[r]
        r += 1
    out = []
    for v in M[:r]:
        v = np.where(np.abs(v) < 1e-6 * np.abs(v).max(), 0.0, v)
        out.append(v / np.abs(v).max())
    return out


def _identifiability(params: BoucWenParams, data: Sequence[_Data], w: FloatArray, offsets: bool,
                     rec: Recording, jac: FloatArray | None = None) -> dict[str, Any]:
    """Rank and null directions of the column-normalised Jacobian (``jac`` if given, else central differences)."""
    layout = _Layout.full(*params.shape)
    names = layout.names(rec.inputs, rec.outputs)
    J = _jacobian(params, layout, data, w, offsets) if jac is None else jac
    norms = np.linalg.norm(J, axis=0)
    top = float(norms.max(initial=0.0))
    unexcited = [names[c] for c in range(len(names)) if norms[c] <= 1e-9 * top]
    live = [c for c in range(len(names)) if norms[c] > 1e-9 * top]
    Jn = J[:, live] / norms[live]
    _, s, Vt = np.linalg.svd(Jn, full_matrices=False)
    rel = s / s[0]
    nulls = []
    basis = _sparse_basis(Vt[rel < NULL_RTOL] / norms[live])  # in parameter units
    for v in basis:
        terms = [(names[live[c]], float(v[c])) for c in np.flatnonzero(np.abs(v) > 0.05)]
        desc = " ".join(f"{'+' if c >= 0 else '-'}{abs(c):.3g}*{nm}" for nm, c in terms)
        entry: dict[str, Any] = {"direction": desc, "terms": {nm: c for nm, c in terms}}
        if len(terms) == 2 and {t[0].split("[")[0] for t in terms} == {"D", "A"} and \
                terms[0][0].split("[")[1] == terms[1][0].split("[")[1] and terms[0][1] * terms[1][1] > 0:
            cell = terms[0][0].split("[")[1].rstrip("]")
            entry["determined"] = f"D[{cell}] - A[{cell}]"
        nulls.append(entry)
    report = {
        "n_parameters": len(names),
        "structural_zeros": "B and Gamma columns j >= n (over-actuated) have no effect and are fixed at 0"
        if params.n_inputs > params.n_outputs else "none",
        "rank": int(np.sum(rel >= NULL_RTOL)),
        "n_excited": len(live),
        "condition": float(rel[-1] ** -1) if rel[-1] > 0 else float("inf"),
        "not_excited": unexcited,
        "undetermined": nulls,
        "threshold": NULL_RTOL,
    }
    return report


# --------------------------------------------------------------------------
# fit quality
# --------------------------------------------------------------------------


def fit_quality(params: BoucWenParams, rec: Recording, *, offsets: bool = True,
                experiments: Sequence[str] | None = None) -> dict[str, Any]:
    """RMS error of the model on every experiment and on every transfer.

    Per experiment and output: RMS in µm and in % of that output's range in
    that experiment.  Per transfer (output i, input j) from the experiments
    that move U_j alone: pooled RMS in µm and in % of the output's range.
    """
    per_exp: dict[str, Any] = {}
    transfers: dict[str, dict[str, list[float]]] = {}
    for e in rec.experiments:
        if experiments is not None and e.name not in experiments:
            continue
        r = e.Y - simulate(params, e.U)
        off = r.mean(axis=0) if offsets else np.zeros(r.shape[1])
        r = r - off
        rng = np.ptp(e.Y, axis=0)
        rms = np.sqrt(np.mean(r**2, axis=0))
        per_exp[e.name] = {
            out: {"rms_um": float(rms[i]), "range_um": float(rng[i]),
                  "rms_pct": float(100 * rms[i] / rng[i]) if rng[i] > 0 else None,
                  "offset_um": float(off[i])}
            for i, out in enumerate(rec.outputs)
        }
        moved = excited_inputs(e.U, rec.inputs)
        if len(moved) == 1:
            for i, out in enumerate(rec.outputs):
                t = transfers.setdefault(f"{out}<-{moved[0]}", {"sq": [], "n": [], "range": []})
                t["sq"].append(float(np.sum(r[:, i] ** 2)))
                t["n"].append(float(r.shape[0]))
                t["range"].append(float(rng[i]))
    tr = {}
    for key, t in transfers.items():
        rms = float(np.sqrt(sum(t["sq"]) / sum(t["n"])))
        rng = max(t["range"])
        tr[key] = {"rms_um": rms, "range_um": rng, "rms_pct": float(100 * rms / rng) if rng > 0 else None}
    worst = max((v["rms_pct"] for v in tr.values() if v["rms_pct"] is not None), default=None)
    return {"transfers": tr, "experiments": per_exp, "offsets_removed": offsets, "worst_transfer_rms_pct": worst}


# --------------------------------------------------------------------------
# entry point
# --------------------------------------------------------------------------


def identify(rec: Recording, options: IdentifyOptions | None = None, *,
             progress: Callable[[str], None] | None = None) -> IdentifyResult:
    """Identify the multivariable Bouc-Wen model of ``rec`` (paper Sec. IV).

    Parameters
    ----------
    rec : Recording
        Experiments with inputs in V and outputs in µm.
    options : IdentifyOptions, optional
    progress : callable, optional
        Called with the name of each stage as it starts.

    Raises
    ------
    IdentificationError
        When the data cannot pose the problem or a fit does not converge.
    """
    opts = options or IdentifyOptions()
    say = progress or (lambda _s: None)
    data = _prepare(rec, opts)
    scales = _output_scales(data, rec.n_outputs)
    stages: list[dict[str, Any]] = []
    has_single = any(len(d.excited) == 1 for d in data)
    has_multi = any(len(d.excited) > 1 for d in data)
    if opts.method == "staged" and not has_single:
        raise IdentificationError("the staged procedure needs experiments that move one input at a time; none found")
    covered: set[int] = set()
    jac = None
    if has_single:
        say("direct and coupling transfers (staged, Eq. 10 and 13)")
        params, covered = _staged(data, rec, opts, scales, stages)
    else:
        params = _linear_start(data, rec)
    all_inputs = set(range(rec.n_inputs))
    joint = opts.method == "joint" or (opts.method == "auto" and (has_multi or covered != all_inputs))
    if joint:
        say("joint refinement of all parameters")
        params, jac = _fit_joint(params, _fit_set(data), opts, scales, stages)
    method = "staged+joint" if (has_single and joint) else ("joint" if joint else "staged")
    say("identifiability")
    used = _fit_set(data) if joint else _fit_set([d for d in data if len(d.excited) == 1])
    ident = _identifiability(params, used, scales, opts.offsets, rec, jac)
    ident["method"] = method
    ident["split_convention"] = SPLIT_CONVENTION if not joint or any(
        "determined" in u for u in ident["undetermined"]) else "not needed: the data determine every split"
    fit = fit_quality(params, rec, offsets=opts.offsets, experiments=[d.name for d in data])
    return IdentifyResult(params=params, fit=fit, identifiability=ident, stages=stages)
