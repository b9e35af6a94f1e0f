"""Typed dependencies of the routes: settings, the job store, a process, a job.

A route states what it needs in its signature (``job: JobDep``) and gets it
checked: an unknown process or job never reaches the route body, it is a
404 problem raised here. The dependencies that do no I/O are ``async def``
so that FastAPI runs them on the event loop instead of paying a thread
hand-off for each (``get_job`` reads the database and stays in the pool).
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Path, Request

from .. import problems
from ..executors import Executor
from ..processes import PROCESSES, Process
from ..queue import JobRecord, JobStore
from ..settings import Settings


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


async def get_store(request: Request) -> JobStore:
    return request.app.state.store


async def get_executor(request: Request) -> Executor:
    return request.app.state.executor


SettingsDep = Annotated[Settings, Depends(get_settings)]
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


def get_job(
    job_id: Annotated[str, Path(description="job identifier")], store: StoreDep
) -> JobRecord:
    record = store.get(job_id)
    if record is None:
        raise problems.no_such_job(job_id)
    return record


ProcessDep = Annotated[Process, Depends(get_process)]
JobDep = Annotated[JobRecord, Depends(get_job)]
