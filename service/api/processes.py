"""Processes: list, describe, execute (OGC API - Processes, Part 1: Core).

``POST /processes/{id}/execution`` with ``Prefer: respond-async`` queues a
job and answers 201 with ``Location: /jobs/{jobID}`` and its statusInfo.
Without the header a synchronous process (``predict``) runs inline and its
results come back with 200; a process that only runs asynchronously is
queued anyway and answers 201 (the standard lets the server choose).
An ``Idempotency-Key`` header makes a retry of the same request return the
same job instead of a second one.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, Header, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import Response
from pydantic import ValidationError
from pydantic_core import to_json

from .. import problems
from ..processes import PROCESSES, LimitError, Process, execute_inline
from .deps import ProcessDep
from .jobs import json_response, status_info
from .links import job_href, process_links
from .models import (
    ExecuteRequest,
    InputDescription,
    Link,
    ProcessDescription,
    ProcessList,
    ProcessSummary,
    StatusInfo,
)

router = APIRouter(tags=["processes"])

PROBLEMS: dict[int | str, dict[str, Any]] = {
    404: {"model": problems.ProblemDocument, "description": "no such process"},
    413: {
        "model": problems.ProblemDocument,
        "description": "over a configured limit (body, particles, steps, output frames, sweep runs)",
    },
    422: {"model": problems.ProblemDocument, "description": "invalid inputs, each bad field named"},
}


def _summary(process: Process) -> ProcessSummary:
    return ProcessSummary(
        id=process.id,
        title=process.title,
        description=process.description,
        version=process.version,
        jobControlOptions=(["sync-execute"] if process.sync else []) + ["async-execute", "dismiss"],
        links=process_links(process.id),
    )


def _resolve(schema: Any, defs: dict[str, Any]) -> Any:
    """Inline the ``$ref``s of a pydantic JSON schema (one input stands alone)."""
    if isinstance(schema, dict):
        ref = schema.get("$ref")
        if isinstance(ref, str) and ref.startswith("#/$defs/"):
            extra = {k: v for k, v in schema.items() if k != "$ref"}
            return {**_resolve(defs[ref.removeprefix("#/$defs/")], defs), **extra}
        return {k: _resolve(v, defs) for k, v in schema.items() if k != "$defs"}
    if isinstance(schema, list):
        return [_resolve(item, defs) for item in schema]
    return schema


def _describe(process: Process) -> ProcessDescription:
    schema = process.inputs_model.model_json_schema()
    defs = schema.get("$defs", {})
    required = set(schema.get("required", []))
    inputs = {
        name: InputDescription(
            title=prop.get("title"),
            description=prop.get("description"),
            minOccurs=1 if name in required else 0,
            schema_=_resolve(prop, defs),
        )
        for name, prop in schema.get("properties", {}).items()
    }
    outputs = {"result": InputDescription(title="results", schema_={"type": "object"})}
    return ProcessDescription(
        **_summary(process).model_dump(), inputs=inputs, outputs=outputs, inputSchema=schema
    )


@router.get("/processes", response_model=ProcessList, summary="List the processes")
async def list_processes() -> ProcessList:
    return ProcessList(
        processes=[_summary(p) for p in PROCESSES.values() if p.available],
        links=[Link(href="/processes", rel="self", type="application/json")],
    )


@router.get(
    "/processes/{process_id}",
    response_model=ProcessDescription,
    response_model_by_alias=True,
    summary="Describe a process and its input schema",
    responses={404: PROBLEMS[404]},
)
async def describe_process(process: ProcessDep) -> ProcessDescription:
    return _describe(process)


async def validated_inputs(
    process: ProcessDep, request: ExecuteRequest, http: Request
) -> dict[str, Any]:
    """The request's inputs parsed by the process's model and checked against the limits.

    422 names each bad field (``inputs.D: Input should be greater than 0``); a
    job over a configured limit is refused (LimitError) before anything is stored.
    Returns the inputs as given (JSON), which is what the job stores.
    CPU only (no I/O), so it runs on the event loop, not in the thread pool.
    """
    try:
        inputs = process.validate(request.inputs)
    except ValidationError as exc:
        raise problems.invalid_input(
            [{**e, "loc": ("inputs", *e["loc"])} for e in exc.errors()]
        ) from None
    try:
        process.check_limits(inputs, http.app.state.settings)
    except LimitError:
        raise  # a 413 (problems.MAPPING)
    except (ValueError, ArithmeticError) as exc:  # e.g. a sweep point whose scene is impossible
        raise problems.bad_inputs(str(exc)) from None
    return inputs.model_dump(mode="json", exclude_unset=True)


def wants_async(prefer: str | None) -> bool:
    tokens = [t.strip().lower() for t in (prefer or "").split(",")]
    return "respond-async" in tokens


@router.post(
    "/processes/{process_id}/execution",
    summary="Execute a process (queue a job, or run predict inline)",
    status_code=201,
    response_model=StatusInfo,
    responses={
        200: {
            "description": "results of a synchronous execution",
            "content": {"application/json": {}},
        },
        201: {"description": "job queued; Location points at it"},
        **PROBLEMS,
        409: {
            "model": problems.ProblemDocument,
            "description": "Idempotency-Key reused for another request",
        },
    },
)
async def execute(
    process: ProcessDep,
    inputs: Annotated[dict[str, Any], Depends(validated_inputs)],
    request: Request,
    prefer: Annotated[str | None, Header(description="'respond-async' to queue a job")] = None,
    idempotency_key: Annotated[str | None, Header(max_length=255)] = None,
):
    # The app's parts come from app.state rather than three more
    # dependencies: FastAPI's dependency solving is a good part of a small
    # request's CPU. Blocking work (a stored law read from the database, a
    # submission's write) goes to the thread pool, once; predict with the
    # paper's law is CPU only (~0.3 ms) and runs here: a thread hop would
    # cost a third of it.
    state = request.app.state
    settings, store, executor = state.settings, state.store, state.executor
    if process.sync and not wants_async(prefer):
        if _reads_nothing(process, inputs):
            outputs = run_inline(process, inputs, settings, None)
        else:
            outputs = await run_in_threadpool(run_inline, process, inputs, settings, store)
        # outputs are JSON-safe; non-finite floats become null as in stored results
        return Response(to_json(outputs, inf_nan_mode="null"), media_type="application/json")
    record, created = await run_in_threadpool(
        executor.submit, process.id, inputs, idempotency_key=idempotency_key
    )
    headers = {"Location": job_href(record.id)}
    if wants_async(prefer):
        headers["Preference-Applied"] = "respond-async"
    if not created:
        headers["Idempotent-Replayed"] = "true"
    return json_response(status_info(record), 201, headers)


def _reads_nothing(process: Process, inputs: dict[str, Any]) -> bool:
    """A synchronous run that touches neither the database nor files."""
    return process.id == "predict" and inputs.get("law", "paper") == "paper"


def run_inline(process: Process, inputs: dict[str, Any], settings, store) -> Any:
    """A synchronous execution: the process's outputs, or a 422 naming what is wrong."""
    try:
        # processes return JSON-safe dicts (see processes/base.py): no jsonable_encoder pass
        return execute_inline(process.id, inputs, data_dir=settings.data_dir, store=store)
    except ValueError as exc:  # raised by the law for inputs it cannot evaluate
        raise problems.bad_inputs(str(exc)) from None
