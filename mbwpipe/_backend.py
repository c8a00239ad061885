"""Where a campaign's independent tasks run: processes on this machine, or a Dask cluster.

One function, :func:`map_in_order`, serves every campaign (the blind check's trials, the compensator's
sweep over perturbed plants): it calls a picklable, module-level function on each argument tuple and
returns the results in the order of the arguments, whatever the backend, the number of workers or the
order in which the tasks finish.  No result is combined with another here, so the same arguments give
the same results, bit for bit, on one process, on several, or on a cluster.

- Local (no scheduler): ``jobs`` spawned processes (0: every core), each with ``cores // processes``
  threads (:func:`mbwpipe._threads.shared_by`); one process runs the tasks in this one.
- Dask (``scheduler`` an address such as ``tcp://HOST:8786``): ``distributed.Client(scheduler)``, each
  task sent to a worker.  ``distributed`` is imported only then (``pip install mbwpipe[cluster]``).  On
  the worker each task runs with one mbwpipe thread (``MBWPIPE_THREADS=1`` unless the worker's
  environment sets it) and numpy's BLAS on one thread, as in the local processes: a worker process with
  several task threads runs several tasks at once, and threads beside them only contend.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any, TypeVar

from . import _threads
from .errors import InputError

R = TypeVar("R")
CONNECT_TIMEOUT_S = 10.0  # how long to try reaching a Dask scheduler before giving up, s
CLUSTER_EXTRA = "mbwpipe[cluster]"


def _call(func: Callable[..., R], args: tuple[Any, ...]) -> R:
    return func(*args)


def _on_worker(func: Callable[..., R], args: tuple[Any, ...]) -> R:
    """Run one task on a Dask worker: one mbwpipe thread and one BLAS thread in its process."""
    from threadpoolctl import threadpool_limits

    os.environ.setdefault(_threads.ENV, "1")
    threadpool_limits(limits=1, user_api="blas")  # for the worker process, not restored: every task wants it
    return func(*args)


def map_in_order(func: Callable[..., R], args: Sequence[tuple[Any, ...]], *, jobs: int = 0,
                 scheduler: str | None = None, progress: Callable[[int, R], None] | None = None,
                 connect_timeout_s: float | None = None) -> list[R]:
    """``[func(*a) for a in args]``, on local processes or on a Dask cluster.

    Parameters
    ----------
    func : callable
        A module-level function (it is pickled by reference to the workers).
    args : sequence of tuple
        The positional arguments of each task (picklable).
    jobs : int, optional
        Local processes, >= 0 (0: every core); ignored with ``scheduler``.
    scheduler : str, optional
        Address of a Dask scheduler (``tcp://HOST:8786``); None: local processes.
    progress : callable, optional
        Called as ``progress(index, result)`` once per finished task, in this process: in the order of
        ``args`` locally, in the order the tasks finish on a cluster.
    connect_timeout_s : float, optional
        How long to try reaching the scheduler, s (default :data:`CONNECT_TIMEOUT_S`).

    Returns
    -------
    list
        The results, in the order of ``args``.

    Raises
    ------
    InputError
        ``jobs`` < 0; with ``scheduler``: ``distributed`` not installed, or no scheduler reached within the
        timeout.  Any error of a task is raised again here, with its own type.
    """
    if jobs < 0:
        raise InputError(f"jobs must be >= 0, got {jobs}")
    if scheduler is not None:
        timeout = CONNECT_TIMEOUT_S if connect_timeout_s is None else float(connect_timeout_s)
        return _on_cluster(func, args, scheduler, progress, timeout)
    results: list[R] = []
    workers = min(jobs or os.cpu_count() or 1, len(args))
    if workers <= 1:
        for i, a in enumerate(args):
            results.append(func(*a))
            if progress:
                progress(i, results[-1])
        return results
    import multiprocessing as mp

    with _threads.shared_by(workers), ProcessPoolExecutor(max_workers=workers,
                                                          mp_context=mp.get_context("spawn")) as pool:
        for i, res in enumerate(pool.map(_call, [func] * len(args), args)):
            results.append(res)
            if progress:
                progress(i, res)
    return results


def connect(scheduler: str, timeout_s: float) -> Any:
    """A ``distributed.Client`` of the scheduler at ``scheduler``.

    Parameters
    ----------
    scheduler : str
        The scheduler's address (``tcp://HOST:8786``).
    timeout_s : float
        How long to try, s.

    Returns
    -------
    distributed.Client

    Raises
    ------
    InputError
        ``distributed`` is not installed, or no scheduler answered within ``timeout_s``.
    """
    try:
        from distributed import Client
    except ImportError:
        raise InputError(f"--scheduler needs dask's distributed, which is not installed: pip install "
                         f"'{CLUSTER_EXTRA}'") from None
    try:
        return Client(scheduler, timeout=timeout_s, set_as_default=False)
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        why = " ".join(str(exc).split()) or type(exc).__name__
        raise InputError(f"no Dask scheduler reached at {scheduler} within {timeout_s:g} s ({why})") from None


def _on_cluster(func: Callable[..., R], args: Sequence[tuple[Any, ...]], scheduler: str,
                progress: Callable[[int, R], None] | None, timeout_s: float) -> list[R]:
    """The tasks on a Dask cluster; results gathered in the order of ``args``."""
    client = connect(scheduler, timeout_s)
    from distributed import as_completed

    with client, client.as_current():  # as_completed finds its client as the current one
        futures = client.map(_on_worker, [func] * len(args), list(args), pure=False)
        where = {f.key: i for i, f in enumerate(futures)}
        for fut in as_completed(futures):
            res = fut.result()  # a task's error is raised here, with its type
            if progress:
                progress(where[fut.key], res)
        return [f.result() for f in futures]
