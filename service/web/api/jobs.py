"""Jobs: list, status, dismiss, results, trajectory, progress events, plots."""

from __future__ import annotations

import json
import time
from enum import Enum
from pathlib import Path
from typing import Annotated, Any
from urllib.parse import urlencode

from fastapi import APIRouter, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse, RedirectResponse, Response, StreamingResponse
from floclab.service.processes import PROCESSES
from floclab.service.settings import Settings
from floclab.service.store.files import (
    DamagedFile,
    check_trajectory,
    delete_job_files,
    existing_trajectory_path,
    plots_dir,
)
from floclab.service.store.jobs import COMPILING_PREFIX
from floclab.service.store.records import Cursor, JobRecord
from floclab.service.web import html, problems
from floclab.service.web.api import plots
from floclab.service.web.api.deps import (
    ExecutorDep,
    JobDep,
    JobIdPath,
    SettingsDep,
    StoreDep,
    WatcherDep,
    find_job,
    read_in_thread,
)
from floclab.service.web.api.links import TRAJECTORY_PROCESSES, job_links
from floclab.service.web.api.models import JSON, JobList, JobStatus, StatusInfo
from floclab.service.web.api.outputs import results_document
from pydantic import BaseModel
from pydantic_core import to_json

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


def status_document(job: JobRecord) -> dict[str, Any]:
    """The statusInfo of ``job`` as :class:`StatusInfo` serializes it, built as a dict.

    Every status answer, submission and job of a list has one: building the
    model and its Link models and serializing them through their
    ``Document`` serializer cost about four times as much (docs/service-internals.md,
    "Performance").
    The members are StatusInfo's, in its order, unset ones left out
    (``tests/service/web/api/test_api.py`` checks that the two agree).
    """
    doc = {
        "jobID": job.id,
        "processID": job.process,
        "type": "process",
        "status": job.status,
        "message": job.message,
        "progress": int(round(job.progress)),
        "created": job.created,
        "started": job.started,
        "finished": job.finished,
        "updated": job.updated,
        "parentID": job.parent_id,
        "attempts": job.attempts,
        "compiling": bool(job.message and job.message.startswith(COMPILING_PREFIX)),
        "links": job_links(job),
    }
    return {key: value for key, value in doc.items() if value is not None}


def status_info(job: JobRecord) -> StatusInfo:
    """The statusInfo of ``job`` as a model (the events stream, tests)."""
    return StatusInfo.model_validate(status_document(job))


def json_response(document: BaseModel, status_code: int = 200, headers=None) -> Response:
    """A response model serialized once, by pydantic-core.

    Routes declare their ``response_model`` for the OpenAPI document but
    return this, so FastAPI does not validate and serialize the model a
    second time (a third of a small route's CPU).
    """
    return Response(document.model_dump_json(), status_code, headers, media_type="application/json")


def json_bytes(document: dict[str, Any], status_code: int = 200, headers=None) -> Response:
    """A document built as a dict (:func:`status_document`) serialized by pydantic-core
    (datetimes as StatusInfo writes them)."""
    return Response(to_json(document), status_code, headers, media_type="application/json")


def _relative(request: Request, **params) -> str:
    url = request.url.remove_query_params(["offset", "cursor"])
    url = url.include_query_params(**{k: v for k, v in params.items() if v is not None})
    return f"{url.path}?{url.query}" if url.query else url.path


def _cursor(token: str | None) -> Cursor | None:
    if token is None:
        return None
    try:
        return Cursor.decode(token)
    except ValueError as exc:
        raise problems.invalid_input(
            [{"loc": ("query", "cursor"), "msg": str(exc), "type": "value_error"}]
        ) from None


def _report_index(status, processes, parent) -> str:
    """The report's job index for the first status and process asked for (it takes one each)."""
    query = {"status": status[0] if status else None}
    query.update(process=processes[0] if processes else None, parent=parent)
    args = urlencode({k: v for k, v in query.items() if v})
    return "/report" + (f"?{args}" if args else "")


@router.get(
    "/jobs",
    response_model=JobList,
    summary="List jobs (newest first)",
    responses={303: {"description": "a browser asking for HTML: see the report's job index"}},
)
async def list_jobs(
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
    offset: Annotated[
        int, Query(ge=0, le=MAX_OFFSET, description="skip this many jobs (slow: prefer cursor)")
    ] = 0,
    cursor: Annotated[
        str | None,
        Query(max_length=200, description="from a 'next' link: the page after the one it ends"),
    ] = None,
):
    """Newest first. The ``next`` link carries a cursor (the last job of this
    page), so paging costs the same on page 1000 as on page 1 and jobs
    submitted meanwhile neither repeat nor skip entries."""
    if html.wants_html(request):  # a person's browser: the report's job index, same filters
        return RedirectResponse(_report_index(status, processID or process, parent), 303)
    after = _cursor(cursor)
    page = await read_in_thread(
        request,
        store.page,
        status,
        processID or process,
        parent,
        limit=limit,
        offset=offset,
        after=after,
    )

    # a JobList as a dict (see status_document), links as Link serializes them
    def link(href: str, rel: str) -> dict[str, str]:
        return {"href": href, "rel": rel, "type": JSON}

    links = [link(_relative(request, cursor=cursor, offset=offset or None), "self")]
    if page.next is not None:
        links.append(link(_relative(request, cursor=page.next.encode()), "next"))
    if offset > 0:
        previous = max(0, offset - limit) or None
        links.append(link(_relative(request, cursor=cursor, offset=previous), "prev"))
    return json_bytes(
        {
            "jobs": [status_document(r) for r in page.jobs],
            "links": links,
            "numberMatched": page.total or 0,
            "numberReturned": len(page.jobs),
        }
    )


@router.get(
    "/jobs/{job_id}",
    response_model=StatusInfo,
    summary="Status of a job (HTML for a browser: the report's page of the job)",
    responses={**NOT_FOUND, 200: {"content": html.HTML_RESPONSE}},
)
async def get_status(request: Request, job_id: JobIdPath):
    job = await find_job(request, job_id)  # not a dependency: see deps.find_job
    if html.wants_html(request):  # a page of the report: it reads more, in the thread pool
        state = request.app.state
        return await run_in_threadpool(job_page, request, job, state.store, state.settings)
    return json_bytes(status_document(job))


def job_page(request: Request, job: JobRecord, store, settings: Settings):
    """The report's page of the job: its status, and its results once it has them."""
    from floclab.service.web.report.pages import job_page as report_job_page

    return report_job_page(request, job, store, settings)


@router.delete(
    "/jobs/{job_id}",
    response_model=StatusInfo,
    responses=NOT_FOUND,
    summary="Dismiss a job: a running one is stopped, a finished one loses its results",
)
async def dismiss(job: JobDep, executor: ExecutorDep, settings: SettingsDep, store: StoreDep):
    return json_bytes(
        status_document(await run_in_threadpool(_dismiss, job.id, executor, store, settings))
    )


def _dismiss(job_id: str, executor, store, settings) -> JobRecord:
    """Dismiss the job; a dismissed job's files go too (a late writer's: store.files.reconcile)."""
    record = executor.cancel(job_id)
    if record.status == "dismissed":
        dismissed = [c.id for c in store.children(record.id) if c.status == "dismissed"]
        for dismissed_id in (record.id, *dismissed):
            delete_job_files(settings.data_dir, dismissed_id)
    return record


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
    if not path.is_file():  # removed behind the service's back (the reconciler marks it)
        raise problems.not_found(f"the trajectory of job {job.id} is missing from the data folder")
    reason = check_trajectory(path)  # a damaged file is an error, never served as data
    if reason is not None:
        raise DamagedFile(job.id, path, reason)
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
def plot(job: JobDep, name: PlotName, settings: SettingsDep) -> Response:
    if job.process not in TRAJECTORY_PROCESSES:
        raise problems.not_found(
            f"job {job.id} is a {job.process} job; only simulate jobs have plots"
        )
    require_successful(job)
    png = plots.cached_png(name.value, job.outputs or {}, plots_dir(settings.data_dir, job.id))
    if isinstance(png, bytes):  # not cached (a full disk)
        return Response(png, media_type="image/png")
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
    watcher: WatcherDep,
    timeout: Annotated[
        float, Query(gt=0, le=3600, description="close the stream after this many seconds")
    ] = 600,
    interval: Annotated[
        float,
        Query(ge=0.05, le=10, description="how soon a change is seen at most, in seconds"),
    ] = 0.5,
) -> StreamingResponse:
    """One ``status`` event (a statusInfo) each time the job changes, then ``end``
    when it reaches a final state, or ``timeout`` after ``timeout`` seconds.

    The stream does not poll the database: it waits on the process's shared
    :class:`floclab.service.web.sse.JobWatcher`, which reads the followed jobs
    only when the database changed."""

    async def stream():
        deadline = time.monotonic() + timeout
        record, n = job, 0
        while True:
            yield _sse("status", status_info(record).model_dump(mode="json"), n)
            n += 1
            if record.terminal:
                yield _sse("end", {"jobID": record.id, "status": record.status})
                return
            while True:
                left = deadline - time.monotonic()
                if left <= 0:
                    yield _sse("timeout", {"jobID": record.id, "status": record.status})
                    return
                fresh = await watcher.wait(record, min(left, KEEPALIVE_SECONDS), interval)
                if fresh is not None:
                    record = fresh
                    break
                if deadline - time.monotonic() > 0:
                    yield ": keep-alive\n\n"

    return StreamingResponse(
        stream(),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )
