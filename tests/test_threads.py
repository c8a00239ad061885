"""_threads: the workers of mbwpipe's pools, and the share of the cores of spawned processes."""

from __future__ import annotations

import os

import numpy as np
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


def test_one_blas_thread_inside_a_stage_restored_after():
    from threadpoolctl import threadpool_info, threadpool_limits

    def blas_threads():
        return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]

    @_threads.one_blas_thread
    def stage(x, *, y=1):
        """A stage."""
        return blas_threads(), x + y

    with threadpool_limits(limits=2, user_api="blas"):
        outside = blas_threads()
        inside, value = stage(1, y=2)
        assert blas_threads() == outside
    assert inside and set(inside) == {1} and value == 3
    assert stage.__doc__ == "A stage." and stage.__wrapped__ is not None


class _Seen(Exception):
    pass


@pytest.mark.parametrize("module, name, stage", [("mbwpipe.identify", "_prepare", "identify"),
                                                  ("mbwpipe.diagnose", "records", "diagnose")])
def test_the_heavy_stages_run_blas_on_one_thread(monkeypatch, module, name, stage):
    import importlib

    from threadpoolctl import threadpool_info, threadpool_limits

    from mbwpipe import BoucWenParams
    from mbwpipe.scenario import draw, record

    mod = importlib.import_module(module)
    seen = []

    def spy(*a, **k):  # the stage's first step: note BLAS's threads, stop there
        seen.extend(i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas")
        raise _Seen

    monkeypatch.setattr(mod, name, spy)
    rec = record(draw(1))
    args = (rec,) if stage == "identify" else (rec, BoucWenParams(D=np.eye(3), A=np.zeros((3, 3)), B=np.zeros((3, 3)),
                                                                   Gamma=np.zeros((3, 3)), inputs=rec.inputs,
                                                                   outputs=rec.outputs))
    with threadpool_limits(limits=2, user_api="blas"), pytest.raises(_Seen):
        getattr(mod, stage)(*args)
    assert seen and set(seen) == {1}
