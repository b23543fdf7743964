"""sweep: the same sweep on this process, a process pool and a Dask cluster gives the same tables."""

from __future__ import annotations

import json

import numpy as np
import pytest

from marsupial_deploy_ros.experiments import reproduce as rp
from marsupial_deploy_ros.experiments.instances import fig42_problem
from marsupial_deploy_ros.experiments.sweep import evaluate, executor_for, mean_sem, run_jobs
from marsupial_deploy_ros.planning.errors import PlanningError

TINY = dict(
    figures=("3.3", "3.4", "4.2", "4.3"),
    trials_ch3=2,
    trials_ch4=3,
    iterations=24,
    overlaps=(0, 3),
    carriers=(2, 3),
    passengers_ch3=(1, 2),
)


def _tables(results: dict) -> dict:
    """Everything but the timings and the executor description."""
    out = {k: v for k, v in results.items() if k not in ("wall_seconds", "cpu_seconds", "settings")}
    assert out  # something to compare
    return out


def _square(x: int) -> int:
    return x * x


def test_mean_sem():
    assert mean_sem([1.0, 2.0, 3.0]) == pytest.approx((2.0, 1.0 / np.sqrt(3.0)))
    assert mean_sem([4.0]) == (4.0, 0.0)
    assert all(np.isnan(mean_sem([])))


def test_run_jobs_in_process_keeps_order_and_pool_gives_the_same_set():
    assert list(run_jobs(_square, range(5))) == [0, 1, 4, 9, 16]
    with executor_for(workers=2) as pool:
        assert pool is not None
        assert sorted(run_jobs(_square, range(5), pool)) == [0, 1, 4, 9, 16]
    with executor_for(workers=1) as none:
        assert none is None


def test_bad_scheduler_address_is_one_line():
    with pytest.raises(PlanningError, match="--scheduler: expected an address"):
        with executor_for(scheduler="not an address"):
            pass
    with pytest.raises(PlanningError, match="--scheduler: cannot connect"):
        with executor_for(scheduler="tcp://127.0.0.1:9", connect_timeout=1.0):
            pass


@pytest.mark.slow
def test_dask_cluster_gives_the_process_pool_table():
    """The reproduction sweep on an in-process Dask LocalCluster equals the process pool's, cell for cell."""
    distributed = pytest.importorskip("dask.distributed")
    pooled = rp.run(rp.Settings(**TINY, workers=2), progress=False)
    serial = rp.run(rp.Settings(**TINY, workers=1), progress=False)
    with (
        distributed.LocalCluster(
            n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        on_dask = rp.run(rp.Settings(**TINY), progress=False, executor=client.get_executor())
        problem = fig42_problem(3, seed=1)
        local = evaluate(problem, "mcts_ssap", 3, seed=5, iterations=24)
        remote = evaluate(problem, "mcts_ssap", 3, seed=5, iterations=24, executor=client.get_executor())
    assert _tables(on_dask) == _tables(pooled) == _tables(serial)
    assert remote.rewards.tolist() == local.rewards.tolist()
    assert (remote.mean_reward, remote.sem) == (local.mean_reward, local.sem)
    md = rp.markdown(on_dask, "marsupial-deploy reproduce --tiny")
    assert md.split("\n", 4)[4] == rp.markdown(pooled, "marsupial-deploy reproduce --tiny").split("\n", 4)[4]


@pytest.mark.slow
def test_cli_scheduler_runs_the_sweep_on_a_dask_cluster(tmp_path, capsys):
    """`reproduce --scheduler ADDRESS` connects to the cluster and writes the --workers run's tables."""
    distributed = pytest.importorskip("dask.distributed")
    from marsupial_deploy_ros.cli import main

    argv = ["reproduce", "--figures", "4.2", "--trials", "2", "--iterations", "16", "--overlaps", "0,2"]
    assert main([*argv, "--workers", "2", "--out", str(tmp_path / "pool"), "--no-progress"]) == 0
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
    ) as cluster:
        address = cluster.scheduler_address
        assert main([*argv, "--scheduler", address, "--out", str(tmp_path / "dask"), "--no-progress"]) == 0
    pool = json.loads((tmp_path / "pool" / "results.json").read_text())
    dask = json.loads((tmp_path / "dask" / "results.json").read_text())
    assert dask["settings"]["scheduler"] == address
    assert _tables(dask) == _tables(pool)
    assert f"on the Dask scheduler {address}" in (tmp_path / "dask" / "results.md").read_text()
    capsys.readouterr()
