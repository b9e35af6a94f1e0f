"""The Dask executor: the same job lifecycle with Dask tasks instead of local processes.

An in-process LocalCluster (threads) keeps it fast; the tasks run the local
workers' run_one, so leases, heartbeats and cancellation are the same.
"""

from __future__ import annotations

import time

import pytest

distributed = pytest.importorskip("distributed")

from floclab.service import db  # noqa: E402
from floclab.service.executors import DaskExecutor, make_executor  # noqa: E402
from floclab.service.queue import JobStore  # noqa: E402
from test_workers import finished, make_settings, wait_for  # noqa: E402  (registers test-sleep)


@pytest.fixture()
def dask_service(tmp_path):
    settings = make_settings(tmp_path, executor="dask", workers=2)
    db.migrate(settings.database_url)
    store = JobStore.from_settings(settings)
    cluster = distributed.LocalCluster(
        n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
    )
    client = distributed.Client(cluster)
    executor = DaskExecutor(settings, store, client=client).start()
    yield executor, store
    executor.shutdown(timeout=5)
    client.close()
    cluster.close()
    store.close()


def test_make_executor_picks_dask(tmp_path):
    settings = make_settings(tmp_path, executor="dask")
    assert isinstance(make_executor(settings, None), DaskExecutor)


def test_jobs_run_as_dask_tasks(dask_service):
    executor, store = dask_service
    ids = [executor.submit("test-sleep", {"seconds": 0.2, "tag": str(i)})[0].id for i in range(4)]
    jobs = [wait_for(lambda i=i: finished(store, i), 60, "dask jobs") for i in ids]
    assert [j.status for j in jobs] == ["successful"] * 4
    assert all(j.worker_id.startswith("dask:") and j.attempts == 1 for j in jobs)
    info = executor.info()
    assert info["kind"] == "dask" and len(info["workers"]) == 1


def test_dismiss_stops_a_dask_task_and_failures_are_reported(dask_service):
    executor, store = dask_service
    long, _ = executor.submit("test-sleep", {"seconds": 60})
    wait_for(lambda: store.get(long.id).status == "running", 60, "the long job")
    t0 = time.monotonic()
    executor.cancel(long.id)
    wait_for(lambda: long.id not in executor.info()["jobs"], 10, "the task to stop")
    assert time.monotonic() - t0 < 8
    assert store.get(long.id).status == "dismissed"
    bad, _ = executor.submit("test-sleep", {"fail": "overlap beyond the bound"})
    done = wait_for(lambda: finished(store, bad.id), 60, "the failing job")
    assert done.status == "failed" and "overlap beyond the bound" in done.message


def test_shutdown_releases_running_dask_jobs(tmp_path):
    settings = make_settings(tmp_path, executor="dask", workers=1)
    db.migrate(settings.database_url)
    store = JobStore.from_settings(settings)
    with (
        distributed.LocalCluster(
            n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        executor = DaskExecutor(settings, store, client=client).start()
        job, _ = executor.submit("test-sleep", {"seconds": 60})
        wait_for(lambda: store.get(job.id).status == "running", 60, "the job")
        executor.shutdown(timeout=5)
    back = store.get(job.id)
    assert back.status == "accepted" and back.attempts == 0
    store.close()
