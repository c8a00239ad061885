"""_threads: the workers of mbwpipe's pools, and the share of the cores of spawned processes."""

from __future__ import annotations

import os

import pytest

from mbwpipe import _threads
from mbwpipe.errors import InputError


def test_workers_from_the_environment(monkeypatch):
    monkeypatch.setenv("MBWPIPE_THREADS", "3")
    assert _threads.workers(10) == 3 and _threads.workers(2) == 2 and _threads.workers(0) == 1
    monkeypatch.delenv("MBWPIPE_THREADS")
    assert _threads.workers(10_000) == (os.cpu_count() or 1)


@pytest.mark.parametrize("bad", ["0", "-2", "two", "1.5"])
def test_bad_thread_count_is_an_input_error(monkeypatch, bad):
    monkeypatch.setenv("MBWPIPE_THREADS", bad)
    with pytest.raises(InputError, match="MBWPIPE_THREADS must be a positive integer"):
        _threads.workers(4)


def test_shared_by_sets_only_what_is_unset_and_restores(monkeypatch):
    monkeypatch.delenv("MBWPIPE_THREADS", raising=False)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "7")  # the user's choice is kept
    monkeypatch.setattr(os, "cpu_count", lambda: 8)
    with _threads.shared_by(4):
        assert os.environ["MBWPIPE_THREADS"] == "2" and os.environ["OMP_NUM_THREADS"] == "2"
        assert os.environ["OPENBLAS_NUM_THREADS"] == "7"
    assert "MBWPIPE_THREADS" not in os.environ and "OMP_NUM_THREADS" not in os.environ
    assert os.environ["OPENBLAS_NUM_THREADS"] == "7"
    with pytest.raises(RuntimeError), _threads.shared_by(16):
        assert os.environ["MBWPIPE_THREADS"] == "1"
        raise RuntimeError
    assert "MBWPIPE_THREADS" not in os.environ  # restored on an error too
