"""Typed dependencies of the routes: settings, the job store, a process, a job.

A route states what it needs in its signature (``job: JobDep``) and gets it
checked: an unknown process or job never reaches the route body, it is a
404 problem raised here. Every dependency is ``async def``: FastAPI runs a
plain ``def`` dependency in the thread pool, a hand-off and back that costs
more CPU than most of them do. ``get_job`` sends its one database read to
the pool itself, once.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Path, Request
from fastapi.concurrency import run_in_threadpool

from .. import problems
from ..executors import Executor
from ..processes import PROCESSES, Process
from ..queue import JobRecord, JobStore
from ..settings import Settings
from ..watch import JobWatcher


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


async def get_process(
    process_id: Annotated[str, Path(description="process identifier")],
) -> Process:
    process = PROCESSES.get(process_id)
    if process is None or not process.available:
        raise problems.no_such_process(
            process_id, sorted(p.id for p in PROCESSES.values() if p.available)
        )
    return process


async def get_job(
    job_id: Annotated[str, Path(description="job identifier")], request: Request
) -> JobRecord:
    record = await run_in_threadpool(request.app.state.store.get, job_id)
    if record is None:
        raise problems.no_such_job(job_id)
    return record


ProcessDep = Annotated[Process, Depends(get_process)]
JobDep = Annotated[JobRecord, Depends(get_job)]
