"""The same sweep on a Dask distributed cluster (LocalCluster on loopback) equals the local one."""

from __future__ import annotations

import pytest

from quadrig_mj.studies import sweep

from test_sweep import SHORT, factory

distributed = pytest.importorskip("distributed")


def test_dask_cluster_gives_the_local_table():
    jobs = sweep.monte_carlo_jobs(["test-lqr", "test-lqr-batch"], 4, 21, SHORT)  # 8 runs
    local = sweep.run_sweep(jobs, workers=1, factory=factory, progress=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None,
                                  worker_dashboard_address=None,
                                  scheduler_kwargs={"dashboard": False}) as cluster:
        remote = sweep.run_sweep(jobs, scheduler=cluster.scheduler_address, factory=factory,
                                 progress=False)
        workers = len(cluster.scheduler_info["workers"])
    assert workers == 2 and len(sweep.plan_tasks(jobs)) >= 2  # both workers had tasks to take
    assert remote.rows == local.rows
