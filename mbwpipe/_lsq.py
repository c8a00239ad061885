"""A small Levenberg-Marquardt solver for output-error fits.

Why not ``scipy.optimize.least_squares``: our residual vectors are long
(1e5 rows) and the parameter count small (<= 4 n k); MINPACK's QR and the
TRF solver's SVD of the full Jacobian cost more than the simulations.  Here
the step solves the normal equations ``(J^T J + lambda diag(J^T J)) dx =
-J^T r`` (Marquardt scaling), so a step costs one ``J^T J`` product.  The
Jacobian is taken by forward differences.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class LMResult:
    x: FloatArray
    fun: FloatArray
    cost: float  # 0.5 * sum(fun**2)
    nfev: int
    n_iter: int
    converged: bool
    message: str
    jac: FloatArray


def jacobian_fd(fun: Callable[[FloatArray], FloatArray], x: FloatArray, f0: FloatArray,
                typical: FloatArray) -> FloatArray:
    """Forward-difference Jacobian, step ``1e-7 * max(|x|, typical)`` per column."""
    J = np.empty((f0.size, x.size))

    def column(c: int) -> None:
        h = 1e-7 * max(abs(x[c]), typical[c])
        xp = x.copy()
        xp[c] += h
        J[:, c] = (fun(xp) - f0) / h

    workers = min(os.cpu_count() or 1, x.size)
    if workers > 1 and f0.size * x.size > 200_000:
        # the model kernels release the GIL: columns run in parallel threads
        with ThreadPoolExecutor(max_workers=workers) as pool:
            list(pool.map(column, range(x.size)))
    else:
        for c in range(x.size):
            column(c)
    return J


def levenberg_marquardt(
    fun: Callable[[FloatArray], FloatArray],
    x0: FloatArray,
    *,
    typical: FloatArray | None = None,
    max_iter: int = 100,
    rtol: float = 1e-10,
) -> LMResult:
    """Minimise ``0.5 * ||fun(x)||^2`` from ``x0``.

    ``typical`` gives the magnitude of each parameter (finite-difference
    steps and the floor of the scaling); default ``max(|x0|, 1e-6)``.
    Converged when the cost or the scaled step change by less than ``rtol``.
    """
    x = np.asarray(x0, dtype=np.float64).copy()
    typ = np.maximum(np.abs(x), 1e-6) if typical is None else np.asarray(typical, dtype=np.float64)
    r = fun(x)
    nfev = 1
    cost = 0.5 * float(r @ r)
    lam = 1e-4
    J = jacobian_fd(fun, x, r, typ)
    nfev += x.size
    message = "iteration limit reached"
    converged = False
    it = 0
    for it in range(1, max_iter + 1):
        A = J.T @ J
        g = J.T @ r
        d = np.sqrt(np.maximum(np.diag(A), 1e-300))
        As = A / np.outer(d, d)
        gs = g / d
        accepted = False
        for _ in range(30):
            try:
                step = -np.linalg.solve(As + lam * np.eye(x.size), gs) / d
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            x_new = x + step
            r_new = fun(x_new)
            nfev += 1
            cost_new = 0.5 * float(r_new @ r_new)
            if np.isfinite(cost_new) and cost_new <= cost:
                accepted = True
                break
            lam *= 4.0
        if not accepted:
            message = "converged: no further decrease along the damped step"
            converged = cost < np.inf
            break
        small_step = float(np.max(np.abs(step) / np.maximum(np.abs(x), typ))) < rtol ** 0.5
        small_gain = (cost - cost_new) <= rtol * max(cost, 1e-300)
        x, r, cost = x_new, r_new, cost_new
        lam = max(lam / 10.0, 1e-12)
        if small_gain or small_step or cost == 0.0:
            converged = True
            message = "converged"
            break
        J = jacobian_fd(fun, x, r, typ)
        nfev += x.size
    return LMResult(x=x, fun=r, cost=cost, nfev=nfev, n_iter=it, converged=converged, message=message, jac=J)
