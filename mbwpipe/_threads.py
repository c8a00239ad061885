"""How many threads a stage may use: ``MBWPIPE_THREADS`` (a positive integer), by default every core.

numpy's BLAS runs on one thread inside the heavy stages (:func:`one_blas_thread`): their matrices are
small to medium and their own threads do the parallel work; BLAS threads beside them only contend
(the realistic rig's diagnosis on 2 cores: 69 s with both, 52 s with BLAS on one thread), and one BLAS
thread makes the results independent of the machine's core count.

The thread pools of mbwpipe (Jacobian columns, simulations of several experiments, held-out folds) take
at most this many workers.  Where several processes share the cores (``make test`` on every core, the
blind campaign's processes), one thread per process wastes nothing on contention: set it to 1 there,
and ``OPENBLAS_NUM_THREADS=1`` for numpy's own threads.  The results do not depend on it, except through
numpy's BLAS (its threads add in another order: differences at the rounding level).
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, TypeVar


from .errors import InputError

ENV = "MBWPIPE_THREADS"
BLAS_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")  # read by numpy's BLAS when it loads
F = TypeVar("F", bound=Callable[..., Any])


def workers(tasks: int) -> int:
    """Workers of a pool for ``tasks`` independent tasks: ``min(tasks, MBWPIPE_THREADS or cores)``, at least 1.

    Parameters
    ----------
    tasks : int
        Number of tasks.

    Returns
    -------
    int

    Raises
    ------
    InputError
        ``MBWPIPE_THREADS`` set to something other than a positive integer.
    """
    raw = os.environ.get(ENV, "").strip()
    if raw:
        try:
            limit = int(raw)
        except ValueError:
            limit = 0
        if limit < 1:
            raise InputError(f"{ENV} must be a positive integer, got {raw!r}")
    else:
        limit = os.cpu_count() or 1
    return max(1, min(limit, tasks))


@contextmanager
def shared_by(processes: int) -> Iterator[None]:
    """While open, processes started from here (``spawn``) share the cores: ``cores // processes`` threads each.

    Sets ``MBWPIPE_THREADS`` and numpy's BLAS thread count (``OPENBLAS_NUM_THREADS``, ``OMP_NUM_THREADS``)
    in the environment the children inherit, unless already set, and restores the environment after.

    Parameters
    ----------
    processes : int
        Processes that run at once.
    """
    each = str(max(1, (os.cpu_count() or 1) // max(processes, 1)))
    saved = {k: os.environ.get(k) for k in (ENV, *BLAS_ENV)}
    for k, v in saved.items():
        if v is None:
            os.environ[k] = each
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)


def one_blas_thread(func: F) -> F:
    """Decorate a stage: numpy's BLAS on one thread while it runs (restored after, threadpoolctl).

    Parameters
    ----------
    func : callable
        The stage.

    Returns
    -------
    callable
        The same stage, with the same signature.
    """
    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        from threadpoolctl import threadpool_limits  # here: the command line's start does not pay for it

        with threadpool_limits(limits=1, user_api="blas"):
            return func(*args, **kwargs)

    return wrapper  # type: ignore[return-value]
