"""Nonlinear least squares for the output-error fits of identify.

Two solvers on the same problem statement (a residual, a Jacobian, box
bounds, a budget of evaluations and of wall-clock seconds):

- :func:`levenberg_marquardt`: a small Levenberg-Marquardt on the normal
  equations (Marquardt scaling), bounds by projection; the default;
- :func:`solve_bounded`: ``scipy.optimize.least_squares`` (trust-region
  reflective, bounds, ``x_scale='jac'``).

``make bench`` runs both on the same problems: the first reaches the same
RMS error 1.0-2.2x faster (one J^T J product per step where trf factors
the tall Jacobian), so it is the default and trf stays as the cross-check.
Jacobians come from the caller (identify builds them by forward
differences, in parallel threads: the model kernels release the GIL).
"""

from __future__ import annotations


import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from . import _threads
from ._choices import SolverName as SolverName  # the command line's names

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class LSQResult:
    """Outcome of a least-squares solve.

    Parameters
    ----------
    x : ndarray, shape (p,)
        The solution (the best point evaluated).
    fun : ndarray, shape (m,)
        Residual at ``x``.
    cost : float
        ``0.5 * sum(fun**2)``.
    nfev : int
        Residual evaluations.
    njev : int
        Jacobian evaluations.
    converged : bool
        False when stopped by the evaluation or time budget.
    message : str
        Why it stopped.
    seconds : float
        Wall-clock time, s.
    jac : ndarray, shape (m, p), optional
        The last Jacobian evaluated (at or next to ``x``).
    """

    x: FloatArray
    fun: FloatArray
    cost: float  # 0.5 * sum(fun**2)
    nfev: int
    njev: int
    converged: bool
    message: str
    seconds: float
    jac: FloatArray | None = None  # the last Jacobian evaluated (at or next to x)


class _OutOfTime(Exception):
    pass


def parallel_columns(columns: Sequence[Callable[[], FloatArray]], out: FloatArray) -> FloatArray:
    """Fill ``out[:, c] = columns[c]()``, in threads when the work is large enough to gain from it.

    Parameters
    ----------
    columns : sequence of callable
        One callable per column, each returning an array of shape (m,).
    out : ndarray, shape (m, c)
        Filled in place.

    Returns
    -------
    ndarray, shape (m, c)
        ``out``.
    """
    workers = _threads.workers(len(columns))
    if workers > 1 and out.size > 200_000:
        def one(c: int) -> None:
            out[:, c] = columns[c]()

        with ThreadPoolExecutor(max_workers=workers) as pool:
            list(pool.map(one, range(len(columns))))
    else:
        for c, col in enumerate(columns):
            out[:, c] = col()
    return out


def difference_columns(fun: Callable[[FloatArray], FloatArray], theta: FloatArray, steps: FloatArray, *,
                       f0: FloatArray | None = None) -> list[Callable[[], FloatArray]]:
    """Finite-difference Jacobian columns of ``fun`` at ``theta``, one callable each (for :func:`parallel_columns`).

    Parameters
    ----------
    fun : callable
        theta (p,) -> values (m,).
    theta : ndarray, shape (p,)
        The point.
    steps : ndarray, shape (q,)
        The step of each of the first q parameters (signed; q <= p).
    f0 : ndarray, shape (m,), optional
        ``fun(theta)``: forward differences ``(fun(theta + h e_c) - f0) / h``; without it, central differences
        ``(fun(theta + h e_c) - fun(theta - h e_c)) / 2h``.

    Returns
    -------
    list of callable
        Column c returns d fun / d theta_c, shape (m,).
    """
    def column(c: int) -> Callable[[], FloatArray]:
        def col() -> FloatArray:
            th = theta.copy()
            th[c] += steps[c]
            if f0 is not None:
                return (fun(th) - f0) / steps[c]
            fp = fun(th)
            th[c] -= 2 * steps[c]
            return (fp - fun(th)) / (2 * steps[c])
        return col

    return [column(c) for c in range(len(steps))]


class _Tracked:
    """Wraps the residual: counts evaluations, keeps the best point, enforces the deadline."""

    def __init__(self, fun: Callable[[FloatArray], FloatArray], deadline: float | None) -> None:
        self.fun = fun
        self.deadline = deadline
        self.nfev = 0
        self.best: tuple[float, FloatArray, FloatArray] | None = None

    def __call__(self, x: FloatArray) -> FloatArray:
        if self.deadline is not None and time.perf_counter() > self.deadline and self.best is not None:
            raise _OutOfTime
        r = self.fun(x)
        self.nfev += 1
        cost = 0.5 * float(r @ r)
        if np.isfinite(cost) and (self.best is None or cost < self.best[0]):
            self.best = (cost, x.copy(), r.copy())
        return r


def solve_bounded(fun: Callable[[FloatArray], FloatArray], jac: Callable[[FloatArray, FloatArray], FloatArray],
                  x0: FloatArray, lb: FloatArray, ub: FloatArray, *, max_nfev: int, max_seconds: float | None = None,
                  tol: float = 1e-10) -> LSQResult:
    """Minimise ``0.5 ||fun(x)||^2`` for ``lb <= x <= ub`` by scipy's trust-region reflective method.

    At the deadline the best point so far is returned with ``converged=False``.

    Parameters
    ----------
    fun : callable
        ``fun(x) -> r``, the residual (m,) at a point (p,).
    jac : callable
        ``jac(x, f) -> J``, the Jacobian (m, p) at ``x`` given ``f = fun(x)``.
    x0 : ndarray, shape (p,)
        Start (clipped to the bounds).
    lb, ub : ndarray, shape (p,)
        Lower and upper bounds.
    max_nfev : int
        Budget of residual evaluations.
    max_seconds : float, optional
        Budget of wall-clock time, s (default none).
    tol : float
        Relative tolerance (scipy's ``ftol``, ``xtol`` and ``gtol``).

    Returns
    -------
    LSQResult
        The best point evaluated.
    """
    from scipy.optimize import least_squares  # ~1 s to import: only when this solver is asked for

    t0 = time.perf_counter()
    tracked = _Tracked(fun, None if max_seconds is None else t0 + max_seconds)
    last: dict[str, FloatArray] = {}
    njev = 0

    def f(x: FloatArray) -> FloatArray:
        r = tracked(x)
        last["x"], last["f"] = x.copy(), r
        return r

    def J(x: FloatArray) -> FloatArray:
        nonlocal njev
        njev += 1
        fx = last["f"] if "x" in last and np.array_equal(last["x"], x) else tracked(x)
        last["J"] = jac(x, fx)
        return last["J"]

    x0 = np.clip(np.asarray(x0, dtype=np.float64), lb, ub)
    try:
        res = least_squares(f, x0, jac=J, bounds=(lb, ub), method="trf", x_scale="jac", ftol=tol, xtol=tol,
                            gtol=tol, max_nfev=max_nfev)
        converged, message = bool(res.status > 0), str(res.message)
        x, r = res.x, res.fun
    except _OutOfTime:
        assert tracked.best is not None
        converged, message = False, "time limit reached (the best point so far is returned)"
        x, r = tracked.best[1], tracked.best[2]
    if tracked.best is not None and tracked.best[0] < 0.5 * float(r @ r):
        x, r = tracked.best[1], tracked.best[2]
    return LSQResult(x=x, fun=r, cost=0.5 * float(r @ r), nfev=tracked.nfev, njev=njev, converged=converged,
                     message=message, seconds=time.perf_counter() - t0, jac=last.get("J"))


def levenberg_marquardt(fun: Callable[[FloatArray], FloatArray], jac: Callable[[FloatArray, FloatArray], FloatArray],
                        x0: FloatArray, lb: FloatArray, ub: FloatArray, *, max_nfev: int,
                        max_seconds: float | None = None, tol: float = 1e-10) -> LSQResult:
    """The same problem by Levenberg-Marquardt on the normal equations, steps projected onto the bounds.

    Converged when the decrease that a full Gauss-Newton step predicts is
    below ``tol`` of the cost: a damped step that happens to gain little does
    not stop it, and flat directions (which change nothing) do not hold it up.
    At the deadline the best point so far is returned with ``converged=False``.

    Parameters
    ----------
    fun : callable
        ``fun(x) -> r``, the residual (m,) at a point (p,).
    jac : callable
        ``jac(x, f) -> J``, the Jacobian (m, p) at ``x`` given ``f = fun(x)``.
    x0 : ndarray, shape (p,)
        Start (clipped to the bounds).
    lb, ub : ndarray, shape (p,)
        Lower and upper bounds.
    max_nfev : int
        Budget of residual evaluations.
    max_seconds : float, optional
        Budget of wall-clock time, s (default none).
    tol : float
        Relative tolerance on the cost.

    Returns
    -------
    LSQResult
        The best point evaluated.
    """
    t0 = time.perf_counter()
    tracked = _Tracked(fun, None if max_seconds is None else t0 + max_seconds)
    x = np.clip(np.asarray(x0, dtype=np.float64), lb, ub)
    converged, message, njev = False, "evaluation limit reached", 0
    Jx: FloatArray | None = None
    stalled = 0
    try:
        r = tracked(x)
        cost = 0.5 * float(r @ r)
        lam = 1e-4
        while tracked.nfev < max_nfev:
            Jx = jac(x, r)
            njev += 1
            A = Jx.T @ Jx
            g = Jx.T @ r
            d = np.sqrt(np.maximum(np.diag(A), 1e-300))
            As, gs = A / np.outer(d, d), g / d
            # the decrease a full Gauss-Newton step would bring: at the optimum when it is below tol
            decrement = 0.5 * float(gs @ np.linalg.lstsq(As, gs, rcond=1e-12)[0])
            if decrement <= tol * max(cost, 1e-300) or cost == 0.0:
                converged, message = True, "converged"
                break
            accepted = False
            for _ in range(30):
                try:
                    step = -np.linalg.solve(As + lam * np.eye(x.size), gs) / d
                except np.linalg.LinAlgError:
                    lam *= 10
                    continue
                x_new = np.clip(x + step, lb, ub)
                r_new = tracked(x_new)
                cost_new = 0.5 * float(r_new @ r_new)
                if np.isfinite(cost_new) and cost_new <= cost:
                    accepted = True
                    break
                lam *= 4.0
            if not accepted:
                converged, message = True, "no further decrease along the damped step"
                break
            # no progress three times running: the attainable precision (finite-difference Jacobian) is reached
            stalled = stalled + 1 if (cost - cost_new) <= tol * cost else 0
            x, r, cost = x_new, r_new, cost_new
            lam = max(lam / 10.0, 1e-12)
            if stalled >= STALL_STEPS:
                converged, message = True, "converged (no further progress)"
                break
    except _OutOfTime:
        converged, message = False, "time limit reached (the best point so far is returned)"
    assert tracked.best is not None
    x, r = tracked.best[1], tracked.best[2]
    return LSQResult(x=x, fun=r, cost=0.5 * float(r @ r), nfev=tracked.nfev, njev=njev, converged=converged,
                     message=message, seconds=time.perf_counter() - t0, jac=Jx)


STALL_STEPS = 3  # accepted LM steps in a row gaining less than tol: converged

SOLVERS = {"lm": levenberg_marquardt, "trf": solve_bounded}  # keys: the names of SolverName
