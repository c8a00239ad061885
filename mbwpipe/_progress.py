"""Progress of long work: what the stages report, and how the command line shows it.

A stage takes ``progress``, a callable ``progress(message, done=None, total=None)``: ``message`` says what
starts now, ``done`` of ``total`` units (trials, fit stages, experiments) are finished.  The stages know
nothing of terminals; :class:`Reporter` (used by :mod:`mbwpipe.cli`) shows a rich progress bar with the time
left on a terminal, plain timestamped lines elsewhere (a log, a pipe, CI), nothing with ``--quiet``.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable
from types import TracebackType
from typing import Any, Protocol, TextIO, TypeVar

R = TypeVar("R")


class Progress(Protocol):
    """What a stage calls as its work goes on."""

    def __call__(self, message: str, /, *, done: int | None = None, total: int | None = None) -> None:
        ...  # pragma: no cover - a protocol


def counted(progress: Progress | None, total: int, *, start: int = 0) -> Callable[[str], None]:
    """A stage's steps numbered: each call says that the previous ones are done.

    Parameters
    ----------
    progress : Progress, optional
        Where to report (None: nowhere).
    total : int
        The number of steps of the stage.
    start : int
        The steps done before the first call.

    Returns
    -------
    callable
        ``say(message)``: reports ``message`` with ``done`` = the steps announced before it.
    """
    if progress is None:
        return lambda _message: None
    announced = [start]

    def say(message: str) -> None:
        progress(message, done=min(announced[0], total), total=total)
        announced[0] += 1

    return say


def finished(progress: Progress | None, total: int, describe: Callable[[int, R], str]
             ) -> Callable[[int, R], None] | None:
    """A callback for tasks that finish in any order: each call reports one more of ``total`` done.

    Parameters
    ----------
    progress : Progress, optional
        Where to report (None: nowhere, and no callback).
    total : int
        The number of tasks.
    describe : callable
        ``describe(index, result)``: the line for a finished task.

    Returns
    -------
    callable or None
        ``on_done(index, result)``, as :func:`mbwpipe._backend.map_in_order` calls it.
    """
    if progress is None:
        return None
    count = [0]

    def on_done(index: int, result: R) -> None:
        count[0] += 1
        progress(describe(index, result), done=count[0], total=total)

    return on_done


class Reporter:
    """The command line's view of a stage's progress (a context manager; the instance is the callback).

    Parameters
    ----------
    quiet : bool
        Show nothing.
    stream : file, optional
        Where to show it (default ``sys.stderr``).  A terminal gets a rich progress bar (spinner, message,
        bar, done/total, time elapsed and left) once a count is known; anything else gets one line per
        message, ``  [  12.3 s] message (3/10)``.
    """

    def __init__(self, *, quiet: bool, stream: TextIO | None = None) -> None:
        self.quiet = quiet
        self.stream = sys.stderr if stream is None else stream
        isatty = getattr(self.stream, "isatty", None)
        self.live = (not quiet and callable(isatty) and bool(isatty())
                     and os.environ.get("TERM", "") != "dumb")
        self._t0 = time.perf_counter()
        self._bar: Any = None
        self._task: Any = None

    def __enter__(self) -> Reporter:
        self._t0 = time.perf_counter()
        if self.live:  # rich only here: a command in a pipe or with --quiet does not load it
            from rich.console import Console
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress as Bar, SpinnerColumn, TextColumn,
                                       TimeElapsedColumn, TimeRemainingColumn)

            self._bar = Bar(SpinnerColumn(), TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                            TimeElapsedColumn(), TimeRemainingColumn(), console=Console(file=self.stream),
                            transient=True)
            self._bar.start()
            self._task = self._bar.add_task("", total=None)
        return self

    def __call__(self, message: str, /, *, done: int | None = None, total: int | None = None) -> None:
        if self.quiet:
            return
        if self._bar is not None:
            fields: dict[str, Any] = {"description": message}
            if total is not None:
                fields["total"] = total
            if done is not None:
                fields["completed"] = done
            self._bar.update(self._task, **fields)
            self._bar.refresh()  # messages are few (a trial, a fit stage): show each at once
            return
        count = f" ({done}/{total})" if done is not None and total else ""
        print(f"  [{time.perf_counter() - self._t0:6.1f} s] {message}{count}", file=self.stream, flush=True)

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if self._bar is not None:
            self._bar.stop()  # transient: the bar goes, the command's summary line follows
            self._bar = None
