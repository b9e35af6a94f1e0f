"""Jobs: list, status, dismiss, results, trajectory, progress events, plots."""

from __future__ import annotations

import json
import time
from enum import Enum
from pathlib import Path
from typing import Annotated, Any

import anyio
from fastapi import APIRouter, Query, Request
from fastapi.responses import FileResponse, StreamingResponse

from .. import html, problems
from ..processes import PROCESSES
from ..queue import JobRecord
from ..settings import Settings
from ..storage import existing_trajectory_path, plots_dir
from . import plots
from .deps import ExecutorDep, JobDep, SettingsDep, StoreDep
from .links import TRAJECTORY_PROCESSES, job_links
from .models import JSON, JobList, JobStatus, Link, StatusInfo
from .outputs import results_document

router = APIRouter(tags=["jobs"])

#: the plots a job may have (built from plots.PLOTS, which mypy cannot enumerate)
PlotName = Enum("PlotName", {name: name for name in plots.PLOTS}, type=str)  # type: ignore[misc]
NOT_FOUND: dict[int | str, dict[str, Any]] = {
    404: {"model": problems.ProblemDocument, "description": "no such job, or not available yet"}
}
#: the largest job-list offset (the database takes 64-bit integers; more jobs are not expected)
MAX_OFFSET = 1_000_000_000
#: an events stream without news sends a comment this often (keeps proxies from closing it)
KEEPALIVE_SECONDS = 15.0


def status_info(job: JobRecord) -> StatusInfo:
    return StatusInfo(
        jobID=job.id,
        processID=job.process,
        status=job.status,
        message=job.message,
        progress=int(round(job.progress)),
        created=job.created,
        started=job.started,
        finished=job.finished,
        updated=job.updated,
        parentID=job.parent_id,
        attempts=job.attempts,
        links=job_links(job),
    )


def _relative(request: Request, offset: int) -> str:
    url = request.url.include_query_params(offset=offset)
    return f"{url.path}?{url.query}"


@router.get("/jobs", response_model=JobList, summary="List jobs (newest first)")
def list_jobs(
    request: Request,
    store: StoreDep,
    status: Annotated[
        list[JobStatus] | None, Query(description="only jobs in these states")
    ] = None,
    processID: Annotated[
        list[str] | None, Query(description="only jobs of these processes")
    ] = None,
    process: Annotated[list[str] | None, Query(description="synonym of processID")] = None,
    parent: Annotated[str | None, Query(description="only the runs of this sweep")] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 50,
    offset: Annotated[int, Query(ge=0, le=MAX_OFFSET)] = 0,
) -> JobList:
    records, total = store.list(
        status=status, process=processID or process, parent_id=parent, limit=limit, offset=offset
    )
    links = [Link(href=_relative(request, offset), rel="self", type=JSON)]
    if offset + len(records) < total:
        links.append(Link(href=_relative(request, offset + limit), rel="next", type=JSON))
    if offset > 0:
        links.append(Link(href=_relative(request, max(0, offset - limit)), rel="prev", type=JSON))
    return JobList(
        jobs=[status_info(r) for r in records],
        links=links,
        numberMatched=total,
        numberReturned=len(records),
    )


@router.get(
    "/jobs/{job_id}",
    response_model=StatusInfo,
    summary="Status of a job (HTML for a browser: the report's page of the job)",
    responses={**NOT_FOUND, 200: {"content": html.HTML_RESPONSE}},
)
def get_status(request: Request, job: JobDep, store: StoreDep, settings: SettingsDep):
    if html.wants_html(request):
        return job_page(request, job, store, settings)
    return status_info(job)


def job_page(request: Request, job: JobRecord, store, settings: Settings):
    """The report's page of the job: its status, and its results once it has them."""
    from ..report.pages import job_page as report_job_page

    return report_job_page(request, job, store, settings)


@router.delete(
    "/jobs/{job_id}",
    response_model=StatusInfo,
    responses=NOT_FOUND,
    summary="Dismiss a job (a running job is stopped and its worker freed)",
)
def dismiss(job: JobDep, executor: ExecutorDep) -> StatusInfo:
    return status_info(executor.cancel(job.id))


def require_successful(job: JobRecord) -> None:
    """A problem unless the job finished successfully (its outputs exist)."""
    if job.status == "successful":
        return
    if job.status == "failed":
        raise problems.Problem(
            409,
            "Job failed",
            f"job {job.id} failed: {job.message}; it has no results",
            type=problems.JOB_FAILED,
        )
    if job.status == "dismissed":
        raise problems.Problem(
            410,
            "Job dismissed",
            f"job {job.id} was dismissed; it has no results",
            type=problems.JOB_DISMISSED,
        )
    raise problems.Problem(
        404,
        "Results not ready",
        f"job {job.id} is {job.status} ({job.progress:.0f} %)",
        type=problems.RESULT_NOT_READY,
    )


@router.get(
    "/jobs/{job_id}/results",
    summary="Results of a successful job, keyed by the process's output ids",
    responses={
        **NOT_FOUND,
        200: {"content": {"application/json": {}, **html.HTML_RESPONSE}},
        409: {"model": problems.ProblemDocument, "description": "the job failed"},
        410: {"model": problems.ProblemDocument, "description": "the job was dismissed"},
    },
)
def results(request: Request, job: JobDep, store: StoreDep, settings: SettingsDep) -> Any:
    """The results document: one member per declared output id; files are links."""
    if html.wants_html(request):  # the job's page says what there is, finished or not
        return job_page(request, job, store, settings)
    require_successful(job)
    return results_document(job, PROCESSES.get(job.process), str(request.base_url))


def _trajectory(job: JobRecord, settings: Settings) -> Path:
    """The trajectory file of a successful simulate job, or a 404/409/410 problem."""
    if job.process not in TRAJECTORY_PROCESSES:
        raise problems.not_found(
            f"job {job.id} is a {job.process} job; only simulate jobs have a trajectory"
        )
    require_successful(job)
    path = existing_trajectory_path(settings.data_dir, job.id)
    if not path.is_file():  # pragma: no cover - a successful run always wrote it
        raise problems.not_found(f"the trajectory of job {job.id} is missing from the data folder")
    return path


@router.get(
    "/jobs/{job_id}/trajectory",
    summary="The H5MD trajectory of a simulate job",
    response_class=FileResponse,
    responses={**NOT_FOUND, 200: {"content": {"application/x-hdf5": {}}}},
)
def trajectory(job: JobDep, settings: SettingsDep) -> FileResponse:
    # The file is written under a temporary name and renamed when complete,
    # and is served only once the job is successful: a partial file is never visible.
    path = _trajectory(job, settings)
    return FileResponse(path, media_type="application/x-hdf5", filename=f"{job.id}.h5md")


@router.get(
    "/jobs/{job_id}/plots/{name}.png",
    summary="A plot of a simulate job as PNG",
    response_class=FileResponse,
    responses={**NOT_FOUND, 200: {"content": {"image/png": {}}}},
)
def plot(job: JobDep, name: PlotName, settings: SettingsDep) -> FileResponse:
    if job.process not in TRAJECTORY_PROCESSES:
        raise problems.not_found(
            f"job {job.id} is a {job.process} job; only simulate jobs have plots"
        )
    require_successful(job)
    png = plots.cached_png(name.value, job.outputs or {}, plots_dir(settings.data_dir, job.id))
    return FileResponse(png, media_type="image/png")


def _sse(event: str, data: Any, event_id: int | None = None) -> str:
    head = f"id: {event_id}\n" if event_id is not None else ""
    return f"{head}event: {event}\ndata: {json.dumps(data)}\n\n"


@router.get(
    "/jobs/{job_id}/events",
    summary="Status and progress as Server-Sent Events",
    response_class=StreamingResponse,
    responses={**NOT_FOUND, 200: {"content": {"text/event-stream": {}}}},
)
async def events(
    job: JobDep,
    store: StoreDep,
    timeout: Annotated[
        float, Query(gt=0, le=3600, description="close the stream after this many seconds")
    ] = 600,
    interval: Annotated[
        float, Query(ge=0.05, le=10, description="polling interval in seconds")
    ] = 0.5,
) -> StreamingResponse:
    """One ``status`` event (a statusInfo) each time the job changes, then ``end``
    when it reaches a final state, or ``timeout`` after ``timeout`` seconds."""

    async def stream():
        deadline = time.monotonic() + timeout
        record: JobRecord | None = job
        last, sent_at, n = None, time.monotonic(), 0
        while record is not None:
            info = status_info(record).model_dump(mode="json")
            if info != last:
                yield _sse("status", info, n)
                last, sent_at, n = info, time.monotonic(), n + 1
            elif time.monotonic() - sent_at > KEEPALIVE_SECONDS:
                yield ": keep-alive\n\n"
                sent_at = time.monotonic()
            if record.terminal:
                yield _sse("end", {"jobID": record.id, "status": record.status})
                return
            if time.monotonic() > deadline:
                yield _sse("timeout", {"jobID": record.id, "status": record.status})
                return
            await anyio.sleep(interval)
            record = await anyio.to_thread.run_sync(store.get, job.id)

    return StreamingResponse(
        stream(),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )
