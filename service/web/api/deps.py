"""Typed dependencies of the routes: settings, the job store, a process, a job.

A route states what it needs in its signature (``job: JobDep``) and gets it
checked: an unknown process or job never reaches the route body, it is a
404 problem raised here. Every dependency is ``async def``: FastAPI runs a
plain ``def`` dependency in the thread pool, a hand-off and back that costs
more CPU than most of them do. The hottest routes (an execution, a job's
status) take the path parameter themselves and call :func:`find_process`
or :func:`find_job`: each level of dependencies FastAPI solves costs more
CPU than what it checks. ``get_job`` reads a SQLite file on the event
loop (a primary-key lookup, cheaper than any hop); another database's
read goes to a thread, once (:func:`read_in_thread`). What each of these
costs, measured: docs/service-internals.md, "Performance" (``floclab bench api``).
"""

from __future__ import annotations

import asyncio
import functools
import sqlite3
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Annotated, Any, TypeVar

from fastapi import Depends, Path, Request
from floclab.service.executors.base import Executor
from floclab.service.processes import PROCESSES, Process
from floclab.service.settings import Settings
from floclab.service.store.jobs import JobStore
from floclab.service.store.records import JobRecord
from floclab.service.web import problems
from floclab.service.web.sse import JobWatcher

T = TypeVar("T")

#: threads of the job lookups and lists (each keeps its own SQLite connection): two,
#: so that one slow read (a page of a filter set without its index) does not hold
#: every lookup; more cost more in GIL hand-offs than they overlap (measured:
#: docs/service-internals.md, "Performance")
READ_THREADS = 2


def store_threads() -> tuple[ThreadPoolExecutor, ThreadPoolExecutor]:
    """The pools of :func:`read_in_thread` and of the submissions (one pair per app;
    :class:`~floclab.service.web.api.submissions.SubmissionBatcher` commits on the second).

    Writes get one thread: the store serializes them anyway (one SQLite
    writer, and a lock in :class:`~floclab.service.store.jobs.JobStore`), and
    a write waiting for another process's lock then holds no read thread.
    """
    reads = ThreadPoolExecutor(READ_THREADS, thread_name_prefix="floclab-read")
    return reads, ThreadPoolExecutor(1, thread_name_prefix="floclab-write")


def inline_thread() -> ThreadPoolExecutor:
    """The thread of the synchronous executions that read the store (predict with a
    stored law or calibration; one per app): they run one at a time. Their work is
    CPU (a law's evaluation, numpy's BLAS threads on the cores); run side by side in
    AnyIO's pool they contended for the cores and each took more CPU than alone
    (docs/service-internals.md, "Performance"), and a queue here keeps the event
    loop and the store's threads free meanwhile."""
    return ThreadPoolExecutor(1, thread_name_prefix="floclab-inline")


async def in_inline_thread(request: Request, fn: Callable[..., T], *args: Any) -> T:
    """``fn(*args)`` on the app's inline thread (:func:`inline_thread`), awaited."""
    return await _in_thread(request.app.state.inline_thread, fn, *args)


async def _in_thread(pool: ThreadPoolExecutor, fn: Callable[..., T], *args, **kwargs) -> T:
    """``fn(*args, **kwargs)`` on ``pool``, awaited.

    AnyIO's thread pool (FastAPI's ``run_in_threadpool``) spends several times
    the CPU of the event loop's own executor around each call, more than a job
    lookup itself costs (docs/service-internals.md, "Performance")."""
    loop = asyncio.get_running_loop()
    return await loop.run_in_executor(pool, functools.partial(fn, *args, **kwargs))


async def read_in_thread(request: Request, fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
    """A short blocking read of the store (a lookup, a page) on the app's read threads."""
    return await _in_thread(request.app.state.read_threads, fn, *args, **kwargs)


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


async def get_store(request: Request) -> JobStore:
    return request.app.state.store


async def get_executor(request: Request) -> Executor:
    return request.app.state.executor


async def get_watcher(request: Request) -> JobWatcher:
    return request.app.state.watcher


SettingsDep = Annotated[Settings, Depends(get_settings)]
WatcherDep = Annotated[JobWatcher, Depends(get_watcher)]
ExecutorDep = Annotated[Executor, Depends(get_executor)]
StoreDep = Annotated[JobStore, Depends(get_store)]


#: the path parameters of a process and of a job, as the routes declare them
ProcessIdPath = Annotated[str, Path(description="process identifier")]
JobIdPath = Annotated[str, Path(description="job identifier")]


def find_process(process_id: str) -> Process:
    """The available process ``process_id``, or the 404 problem."""
    process = PROCESSES.get(process_id)
    if process is None or not process.available:
        raise problems.no_such_process(
            process_id, sorted(p.id for p in PROCESSES.values() if p.available)
        )
    return process


async def get_process(process_id: ProcessIdPath) -> Process:
    return find_process(process_id)


async def find_job(request: Request, job_id: str) -> JobRecord:
    """The job ``job_id``, or the 404 problem."""
    store: JobStore = request.app.state.store
    record: JobRecord | None
    if store.reads_locally:
        # One primary-key lookup of a SQLite file in WAL mode (readers do not wait
        # for writers) costs less CPU than the hop to a read thread and back. If the
        # file is locked (WAL recovery) it gives up at once and waits in a thread.
        try:
            record = store.get_nowait(job_id)
        except sqlite3.OperationalError:
            record = await read_in_thread(request, store.get, job_id)
    else:  # another database: a round trip that may wait
        record = await read_in_thread(request, store.get, job_id)
    if record is None:
        raise problems.no_such_job(job_id)
    return record


async def get_job(job_id: JobIdPath, request: Request) -> JobRecord:
    return await find_job(request, job_id)


ProcessDep = Annotated[Process, Depends(get_process)]
JobDep = Annotated[JobRecord, Depends(get_job)]
