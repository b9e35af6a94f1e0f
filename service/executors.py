"""Executors: what runs the queued jobs. One interface, the local pool today, Dask later.

The job queue lives in the database (:class:`floclab.service.queue.JobStore`),
so an executor does not receive work by a function call: it *drains* the
store. ``submit`` therefore writes the job to the store and nudges the
executor; ``cancel`` dismisses the job in the store (the executor's workers
see it at their next heartbeat) and lets the executor apply its own last
resort. The same job lifecycle holds for every executor.

Adding the Dask executor (DESIGN.md, "executors") means one class here:
a ``DaskExecutor(settings, store)`` whose ``start`` connects a
``distributed.Client(settings.dask_scheduler)`` and runs a small loop that
claims jobs from the store and ``client.submit``-s
:func:`floclab.service.workers.run_one` for each (the task opens its own
JobStore, so the lease, heartbeat and cooperative cancellation work
unchanged on a remote machine that can reach the database); ``cancel``
additionally ``future.cancel()``-s. Then :func:`make_executor` picks it
when ``settings.executor == "dask"``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

from .queue import JobRecord, JobStore
from .settings import Settings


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
    def start(self) -> "Executor":
        """Begin taking jobs from the store."""

    @abstractmethod
    def shutdown(self, timeout: float = 10.0) -> None:
        """Stop taking jobs; running jobs go back to the queue."""

    def notify(self) -> None:
        """A job was queued: look for work now rather than at the next poll."""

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

    def __enter__(self) -> "Executor":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.shutdown()


class LocalExecutor(Executor):
    """Local worker processes (:class:`floclab.service.workers.WorkerPool`)."""

    def __init__(self, settings: Settings, store: JobStore):
        from .workers import WorkerPool

        super().__init__(settings, store)
        self.pool = WorkerPool(settings, store)

    def start(self) -> "LocalExecutor":
        self.pool.start()
        return self

    def shutdown(self, timeout: float = 10.0) -> None:
        self.pool.stop(timeout)

    def notify(self) -> None:
        self.pool.notify()

    def info(self) -> dict:
        return {"kind": "local", "workers": self.pool.workers()}


class InlineExecutor(Executor):
    """No workers (``workers = 0``): jobs stay queued until some pool runs them.

    Useful for an API-only instance and for tests of the HTTP layer.
    """

    def start(self) -> "InlineExecutor":
        return self

    def shutdown(self, timeout: float = 10.0) -> None:
        pass

    def info(self) -> dict:
        return {"kind": "none", "workers": []}


def make_executor(settings: Settings, store: JobStore) -> Executor:
    """The executor the settings ask for (local processes unless ``workers`` is 0)."""
    if settings.workers == 0:
        return InlineExecutor(settings, store)
    return LocalExecutor(settings, store)
