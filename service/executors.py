"""Executors: what runs the queued jobs. One interface: local worker processes or Dask.

The job queue lives in the database (:class:`floclab.service.queue.JobStore`),
so an executor does not receive work by a function call: it *drains* the
store. ``submit`` therefore writes the job to the store and nudges the
executor; ``cancel`` dismisses the job in the store (the executor's workers
see it at their next heartbeat) and lets the executor apply its own last
resort. The same job lifecycle holds for every executor.

Two implementations:

* :class:`LocalExecutor` - the embedded default, local worker processes
  (:class:`floclab.service.workers.WorkerPool`);
* :class:`DaskExecutor` - a ``distributed.Client`` to any scheduler
  (``settings.dask_scheduler``; a ``LocalCluster`` when none is given, or
  dask-jobqueue on Slurm/PBS). A dispatcher thread claims jobs from the
  store while the cluster has free threads and ``client.submit``-s the
  local worker's own :func:`floclab.service.workers.run_one` for each. The
  task opens its own JobStore, so lease, heartbeat, progress and
  cooperative cancellation are exactly those of the local workers; the
  Dask workers must reach the database (a SQLite file on a shared disk
  for one machine, or a server database for a real cluster).
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from abc import ABC, abstractmethod
from typing import Any

from .queue import JobRecord, JobStore
from .settings import Settings

log = logging.getLogger("floclab.executors")


class Executor(ABC):
    """Runs the jobs of a JobStore."""

    def __init__(self, settings: Settings, store: JobStore):
        from .processes import load_plugins

        self.settings = settings
        self.store = store
        # The service process must know the same processes as its workers
        # (to list them and validate their inputs): load the plugins here too.
        load_plugins(settings.plugins)

    @abstractmethod
    def start(self) -> Executor:
        """Begin taking jobs from the store."""

    @abstractmethod
    def shutdown(self, timeout: float = 10.0) -> None:
        """Stop taking jobs; running jobs go back to the queue."""

    def notify(self) -> None:
        """A job was queued: look for work now rather than at the next poll.

        Optional: an executor that polls anyway may ignore the hint.
        """
        return None

    def info(self) -> dict:
        """State of the executor for /health."""
        return {"kind": type(self).__name__}

    def submit(self, process: str, inputs: dict, **kwargs) -> tuple[JobRecord, bool]:
        """Queue a job (see :meth:`JobStore.submit`) and wake the workers."""
        record, created = self.store.submit(process, inputs, **kwargs)
        if created:
            self.notify()
        return record, created

    def cancel(self, job_id: str) -> JobRecord:
        """Dismiss a job; a running one stops at its next heartbeat."""
        return self.store.dismiss(job_id)

    def __enter__(self) -> Executor:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.shutdown()


class LocalExecutor(Executor):
    """Local worker processes (:class:`floclab.service.workers.WorkerPool`)."""

    def __init__(self, settings: Settings, store: JobStore):
        from .workers import WorkerPool

        super().__init__(settings, store)
        self.pool = WorkerPool(settings, store)

    def start(self) -> LocalExecutor:
        self.pool.start()
        return self

    def shutdown(self, timeout: float = 10.0) -> None:
        self.pool.stop(timeout)

    def notify(self) -> None:
        self.pool.notify()

    def info(self) -> dict:
        return {"kind": "local", "workers": self.pool.workers()}


_TASK_STORES: dict[str, JobStore] = {}


def _dask_task(settings_dict: dict, job: JobRecord, worker_id: str) -> str:
    """Runs on a Dask worker: one claimed job, through the local workers' code path."""
    from .processes import load_plugins
    from .workers import run_one

    settings = Settings(**settings_dict)
    load_plugins(settings.plugins)
    store = _TASK_STORES.get(settings.database_url)
    if store is None:  # one store (engine, connection pool) per Dask worker process
        store = _TASK_STORES[settings.database_url] = JobStore.from_settings(settings)
    return run_one(store, job, worker_id, settings)


class DaskExecutor(Executor):
    """Jobs run as Dask tasks; the database stays the queue and the source of truth.

    ``client``: an existing ``distributed.Client`` (tests, notebooks); else
    one is made for ``settings.dask_scheduler`` or a LocalCluster of
    ``settings.workers`` single-threaded worker processes.

    Differences from the local pool: a dismissed job stops cooperatively
    (at its next heartbeat) but cannot be SIGKILLed from here; a lost Dask
    worker's job runs again when its lease expires.
    """

    def __init__(self, settings: Settings, store: JobStore, client=None):
        super().__init__(settings, store)
        self.client = client
        self._own_client = client is None
        self._cluster: Any = None  # a distributed.LocalCluster when made here
        self._running: dict[str, tuple[str, Any]] = {}  # job id -> (worker id, future)
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> DaskExecutor:
        if self.client is None:
            from distributed import Client, LocalCluster

            if self.settings.dask_scheduler:
                self.client = Client(self.settings.dask_scheduler)
            else:
                self._cluster = LocalCluster(
                    n_workers=max(1, self.settings.workers),
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=None,
                )
                self.client = Client(self._cluster)
        self._stop.clear()
        self._thread = threading.Thread(target=self._dispatch, name="floclab-dask", daemon=True)
        self._thread.start()
        return self

    def notify(self) -> None:
        self._wake.set()

    def _capacity(self) -> int:
        return max(1, sum(self.client.nthreads().values()))

    def _dispatch(self) -> None:
        settings_dict = self.settings.model_dump(mode="json")
        last_requeue = 0.0
        while not self._stop.is_set():
            try:
                self._reap()
                if time.monotonic() - last_requeue >= self.settings.supervisor_seconds:
                    self.store.requeue_expired()
                    last_requeue = time.monotonic()
                while len(self._running) < self._capacity() and not self._stop.is_set():
                    worker_id = f"dask:{uuid.uuid4().hex[:12]}"
                    job = self.store.claim(worker_id)
                    if job is None:
                        break
                    future = self.client.submit(
                        _dask_task,
                        settings_dict,
                        job,
                        worker_id,
                        key=f"floclab-{job.id}-{job.attempts}",
                        pure=False,
                    )
                    with self._lock:
                        self._running[job.id] = (worker_id, future)
            except Exception:  # keep dispatching whatever happens
                log.exception("dask dispatcher pass failed")
            if self._wake.wait(self.settings.poll_seconds):
                self._wake.clear()

    def _reap(self) -> None:
        """Forget finished tasks; a task that raised fails its job (if still owned)."""
        with self._lock:
            done = [(j, w, f) for j, (w, f) in self._running.items() if f.done()]
            for job_id, _, _ in done:
                del self._running[job_id]
        for job_id, worker_id, future in done:
            if future.status == "error":
                self.store.fail(job_id, worker_id, f"dask task failed: {future.exception()}")
            elif future.status == "cancelled":
                self.store.release(job_id, worker_id, "the dask task was cancelled")

    def cancel(self, job_id: str) -> JobRecord:
        record = self.store.dismiss(job_id)
        with self._lock:
            entry = self._running.get(job_id)
        if entry is not None and entry[1].status == "pending":
            entry[1].cancel()  # not started yet: it never runs
        return record

    def shutdown(self, timeout: float = 10.0) -> None:
        """Stop dispatching; running jobs are released (their tasks stop at the next
        heartbeat) and go back to the queue."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        with self._lock:
            running = list(self._running.items())
        for job_id, (worker_id, _) in running:
            self.store.release(job_id, worker_id, "the service stopped")
        deadline = time.monotonic() + timeout
        for _, (_, future) in running:
            while not future.done() and time.monotonic() < deadline:
                time.sleep(0.05)
        self._running.clear()
        if self._own_client and self.client is not None:
            self.client.close()
            if self._cluster is not None:
                self._cluster.close()

    def info(self) -> dict:
        workers = []
        try:
            import os

            pids = self.client.run(os.getpid)  # {worker address: pid}
            workers = [{"worker_id": a, "pid": pid, "alive": True} for a, pid in pids.items()]
        except Exception:  # the scheduler is unreachable: no workers to report
            pass
        with self._lock:
            jobs = {job_id: worker_id for job_id, (worker_id, _) in self._running.items()}
        scheduler = self.client.scheduler.address if self.client is not None else None
        return {"kind": "dask", "scheduler": scheduler, "workers": workers, "jobs": jobs}


def make_executor(settings: Settings, store: JobStore) -> Executor:
    """The executor the settings ask for: Dask when ``executor == "dask"``, else
    local processes. With ``workers = 0`` (an API-only instance, tests of the
    HTTP layer) the local pool starts no worker: jobs stay queued until some
    pool runs them, and its supervisor still queues again the jobs of workers
    that stopped renewing their lease."""
    if settings.executor == "dask":
        return DaskExecutor(settings, store)
    return LocalExecutor(settings, store)
