"""The least-squares solvers of identify (mbwpipe._lsq) on problems with known solutions."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from mbwpipe._lsq import STALL_STEPS, LSQResult, levenberg_marquardt, parallel_columns, solve_bounded

SOLVERS = pytest.mark.parametrize("solve", [levenberg_marquardt, solve_bounded], ids=["lm", "trf"])
UNBOUNDED = (np.full(2, -np.inf), np.full(2, np.inf))


class Counted:
    """A residual that counts its calls and remembers every point it was evaluated at."""

    def __init__(self, fun):
        self.fun = fun
        self.points: list[np.ndarray] = []

    def __call__(self, x):
        self.points.append(np.array(x, copy=True))
        return self.fun(x)


def linear_problem(seed: int = 0):
    """``r(x) = G x - b`` for a well-conditioned 40 x 3 G: the minimiser is the ordinary least-squares solution."""
    rng = np.random.default_rng(seed)
    G = rng.normal(size=(40, 3))
    b = G @ np.array([1.5, -0.25, 3.0]) + 0.1 * rng.normal(size=40)  # not a zero-residual problem
    x_star = np.linalg.lstsq(G, b, rcond=None)[0]
    return Counted(lambda x: G @ x - b), (lambda x, f: G), x_star


def rosenbrock(x):
    """Residuals of Rosenbrock's function, ``100 (x2 - x1^2)^2 + (1 - x1)^2``: minimum 0 at (1, 1)."""
    return np.array([10.0 * (x[1] - x[0] ** 2), 1.0 - x[0]])


def rosenbrock_jac(x, f):
    return np.array([[-20.0 * x[0], 10.0], [-1.0, 0.0]])


@SOLVERS
def test_linear_least_squares_reaches_the_normal_equations_solution(solve):
    fun, jac, x_star = linear_problem()
    lb, ub = np.full(3, -np.inf), np.full(3, np.inf)
    res = solve(fun, jac, np.zeros(3), lb, ub, max_nfev=100)
    assert isinstance(res, LSQResult)
    assert res.converged, res.message
    np.testing.assert_allclose(res.x, x_star, rtol=0, atol=1e-8)
    # the result's fields describe the point returned
    np.testing.assert_allclose(res.fun, fun.fun(res.x), rtol=0, atol=1e-12)
    assert res.cost == pytest.approx(0.5 * float(res.fun @ res.fun), rel=1e-15)
    assert res.cost == pytest.approx(0.5 * float(np.sum(fun.fun(x_star) ** 2)), rel=1e-10)
    assert res.nfev == len(fun.points) and 1 <= res.njev <= res.nfev
    assert res.jac is not None and res.jac.shape == (40, 3)
    assert 0.0 <= res.seconds < 10.0


@SOLVERS
def test_rosenbrock_from_the_classical_start(solve):
    fun = Counted(rosenbrock)
    res = solve(fun, rosenbrock_jac, np.array([-1.2, 1.0]), *UNBOUNDED, max_nfev=500)
    assert res.converged, res.message
    np.testing.assert_allclose(res.x, [1.0, 1.0], rtol=0, atol=1e-6)
    assert res.cost < 1e-12
    assert res.nfev == len(fun.points) <= 500


@SOLVERS
def test_bounds_are_respected_and_the_start_is_clipped(solve):
    # r = x - target with the target outside the box: the constrained minimiser is the target clipped to the box
    target = np.array([2.0, -3.0, 0.25])
    lb, ub = np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0])
    fun = Counted(lambda x: x - target)
    res = solve(fun, lambda x, f: np.eye(3), np.array([5.0, 5.0, 0.0]), lb, ub, max_nfev=50)
    np.testing.assert_allclose(res.x, [1.0, -1.0, 0.25], rtol=0, atol=1e-9)
    # x0 clipped before the first evaluation (trf then nudges it strictly inside the box, by 1e-10)
    np.testing.assert_allclose(fun.points[0], [1.0, 1.0, 0.0], rtol=0, atol=1e-8)
    pts = np.array(fun.points)
    assert np.all(pts >= lb) and np.all(pts <= ub), "a residual was evaluated outside the bounds"


def test_lm_stops_after_stall_steps_without_progress():
    # at the clipped optimum the gradient does not vanish (the bound is active), so the Gauss-Newton
    # decrement never falls below tol: the solver must stop on STALL_STEPS accepted steps that gain nothing
    target = np.array([2.0, -3.0])
    fun = Counted(lambda x: x - target)
    res = levenberg_marquardt(fun, lambda x, f: np.eye(2), np.zeros(2), np.full(2, -1.0), np.full(2, 1.0),
                              max_nfev=100)
    assert res.converged and res.message == "converged (no further progress)"
    # one evaluation at x0, one step onto the box corner, then STALL_STEPS steps that stay there
    assert res.nfev == 2 + STALL_STEPS
    assert res.cost == pytest.approx(0.5 * (1.0**2 + 2.0**2))


def test_lm_converges_on_the_gauss_newton_decrement_not_the_stall():
    fun, jac, x_star = linear_problem(seed=1)
    res = levenberg_marquardt(fun, jac, np.zeros(3), np.full(3, -np.inf), np.full(3, np.inf), max_nfev=100)
    assert res.converged and res.message == "converged"
    # a linear problem: the first damped Gauss-Newton steps land on the solution, well before any stall count
    assert res.nfev < 2 + STALL_STEPS + 3


@SOLVERS
def test_evaluation_limit_returns_the_best_point_unconverged(solve):
    fun = Counted(rosenbrock)
    x0 = np.array([-1.2, 1.0])
    res = solve(fun, rosenbrock_jac, x0, *UNBOUNDED, max_nfev=3)
    assert not res.converged
    costs = [0.5 * float(rosenbrock(p) @ rosenbrock(p)) for p in fun.points]
    assert res.cost == pytest.approx(min(costs), rel=1e-15)
    assert res.cost < 0.5 * float(rosenbrock(x0) @ rosenbrock(x0))


@SOLVERS
def test_time_limit_returns_the_best_point_so_far(solve):
    fun = Counted(rosenbrock)
    x0 = np.array([-1.2, 1.0])
    res = solve(fun, rosenbrock_jac, x0, *UNBOUNDED, max_nfev=500, max_seconds=0.0)
    assert not res.converged and "time limit" in res.message
    np.testing.assert_array_equal(res.x, x0)  # the only point evaluated before the deadline
    np.testing.assert_array_equal(res.fun, rosenbrock(x0))


def forward_difference_columns(x, h=1e-6):
    """Column closures of a forward-difference Jacobian of a smooth 100,000-sample model at ``x``."""
    s = np.linspace(0.0, 1.0, 100_000)

    def model(p):
        return p[0] * np.sin(2 * np.pi * p[1] * s) + p[2] * s**2 + np.exp(-p[3] * s)

    f0 = model(x)

    def column(c):
        def col():
            xp = x.copy()
            xp[c] += h
            return (model(xp) - f0) / h

        return col

    return [column(c) for c in range(x.size)]


def test_parallel_columns_gives_the_serial_jacobian(monkeypatch):
    monkeypatch.setenv("MBWPIPE_THREADS", "4")  # the threaded path, whatever the machine
    columns = forward_difference_columns(np.array([1.3, 2.0, -0.5, 0.7]))
    threads = set()

    def tracked(col):
        def run():
            threads.add(threading.get_ident())
            return col()

        return run

    serial = np.column_stack([col() for col in columns])
    big = np.full((serial.shape[0], 6), np.nan)  # identify fills a view of a wider matrix
    out = parallel_columns([tracked(c) for c in columns], big[:, :4])
    assert out.base is big
    np.testing.assert_array_equal(big[:, :4], serial)
    assert np.all(np.isnan(big[:, 4:])), "columns outside the view were written"
    assert threads - {threading.get_ident()}, "the large Jacobian was not computed in worker threads"


def test_parallel_columns_small_work_stays_serial_and_in_order():
    order = []

    def column(c):
        def col():
            order.append(c)
            return np.full(10, float(c))

        return col

    out = parallel_columns([column(c) for c in range(3)], np.empty((10, 3)))
    assert order == [0, 1, 2]
    np.testing.assert_array_equal(out, np.tile([0.0, 1.0, 2.0], (10, 1)))
