"""The campaign backend: local processes or a Dask cluster, results in task order, errors in one line."""

from __future__ import annotations

import operator
import socket
import sys

import pytest

from mbwpipe import _backend
from mbwpipe._backend import map_in_order
from mbwpipe.errors import InputError

ARGS = [(i, i + 1) for i in range(6)]
EXPECTED = [i * (i + 1) for i in range(6)]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_local_results_in_order_with_progress_per_task():
    seen: list[tuple[int, int]] = []
    assert map_in_order(operator.mul, ARGS, jobs=1, progress=lambda i, r: seen.append((i, r))) == EXPECTED
    assert seen == list(enumerate(EXPECTED))
    assert map_in_order(operator.mul, [], jobs=1) == []


def test_local_processes_give_the_same_results():
    assert map_in_order(operator.mul, ARGS, jobs=2) == EXPECTED


def test_negative_jobs_refused():
    with pytest.raises(InputError, match="jobs must be >= 0"):
        map_in_order(operator.mul, ARGS, jobs=-1)


def test_missing_distributed_is_one_line_telling_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    with pytest.raises(InputError, match=r"pip install 'mbwpipe\[cluster\]'") as err:
        map_in_order(operator.mul, ARGS, scheduler="tcp://127.0.0.1:8786")
    assert "\n" not in str(err.value)


def test_unreachable_scheduler_is_one_line_after_the_timeout():
    pytest.importorskip("distributed")
    address = f"tcp://127.0.0.1:{_free_port()}"  # nobody listens there
    with pytest.raises(InputError, match=f"no Dask scheduler reached at {address} within 1 s") as err:
        map_in_order(operator.mul, ARGS, scheduler=address, connect_timeout_s=1.0)
    assert "\n" not in str(err.value)


@pytest.fixture(scope="module")
def cluster():
    """A real Dask cluster of two worker processes with one thread each, for this module's tests."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=50) as c:
        yield c.scheduler_address


@pytest.mark.cluster
@pytest.mark.xdist_group("cluster")
def test_cluster_results_in_order_and_task_errors_raised_with_their_type(cluster):
    seen: list[int] = []
    assert map_in_order(operator.mul, ARGS, scheduler=cluster, progress=lambda i, r: seen.append(i)) == EXPECTED
    assert sorted(seen) == list(range(len(ARGS)))  # once per task, in the order they finished
    with pytest.raises(ZeroDivisionError):
        map_in_order(operator.truediv, [(1, 1), (1, 0)], scheduler=cluster)


@pytest.mark.slow
@pytest.mark.cluster
@pytest.mark.xdist_group("cluster")
def test_blind_on_a_cluster_scores_as_local_processes(cluster, tmp_path):
    from mbwpipe.blind import blind
    from mbwpipe.formats.blind import write_blind

    # four trials of the compound campaign on the paper suite (its cheapest: 3-5 s each on one thread)
    lines: list[tuple[str, int | None, int | None]] = []
    on_cluster = blind(4, start=2, suite="paper", scheduler=cluster,
                       progress=lambda m, done=None, total=None: lines.append((m, done, total)))
    local = blind(4, start=2, suite="paper", jobs=1)  # in this process: no start-up of two more
    assert [t["seed"] for t in on_cluster.trials] == [2, 3, 4, 5]
    assert [(done, total) for _, done, total in lines] == [(1, 4), (2, 4), (3, 4), (4, 4)]  # as they finish
    write_blind(tmp_path / "cluster.json", on_cluster)
    write_blind(tmp_path / "local.json", local)
    assert (tmp_path / "cluster.json").read_bytes() == (tmp_path / "local.json").read_bytes()


@pytest.mark.cluster
@pytest.mark.xdist_group("cluster")
def test_sweep_on_a_cluster_gives_the_local_figures(cluster, tmp_path):
    from mbwpipe.formats.rig import load_rig
    from mbwpipe.formats.sweep import write_sweep
    from mbwpipe.sweep import sweep

    params = load_rig("pt230_94_ideal").params
    write_sweep(tmp_path / "cluster.json", sweep(params, plants=2, spread=0.1, seed=4, scheduler=cluster))
    write_sweep(tmp_path / "local.json", sweep(params, plants=2, spread=0.1, seed=4, jobs=1))
    assert (tmp_path / "cluster.json").read_bytes() == (tmp_path / "local.json").read_bytes()


@pytest.mark.cluster
@pytest.mark.xdist_group("cluster")
def test_blind_command_line_with_an_unreachable_scheduler_writes_nothing(tmp_path, monkeypatch):
    pytest.importorskip("distributed")
    from typer.testing import CliRunner

    from mbwpipe.cli import app

    monkeypatch.setattr(_backend, "CONNECT_TIMEOUT_S", 1.0)
    address = f"tcp://127.0.0.1:{_free_port()}"
    res = CliRunner().invoke(app, ["blind", "--trials", "2", "--scheduler", address, "-o", str(tmp_path / "b.json"),
                                   "--report", str(tmp_path / "b.md"), "-q"])
    assert res.exit_code == 2
    assert f"mbwpipe blind: error: no Dask scheduler reached at {address}" in res.output
    assert len(res.output.strip().splitlines()) == 1
    assert not list(tmp_path.iterdir())
