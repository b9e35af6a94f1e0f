"""Processes: list, describe, execute (OGC API - Processes, Part 1: Core).

``POST /processes/{id}/execution`` with ``Prefer: respond-async`` queues a
job and answers 201 with ``Location: /jobs/{jobID}`` and its statusInfo.

Synchronous execution (200 with the results document, ``Preference-Applied:
respond-sync``):

* ``predict`` runs inline in the request, with or without ``Prefer:
  respond-sync`` (unless ``respond-async`` is asked for);
* ``simulate`` with ``Prefer: respond-sync`` runs synchronously when its cost,
  N x time steps, is at most ``Settings.max_sync_particle_steps``
  (``FLOCLAB_MAX_SYNC_PARTICLE_STEPS``, default 2e7, about a second of one
  core). It is queued as a job like any other and the request waits for a
  worker to finish it (at most ``sync_timeout_seconds``): the numba engine
  never runs in the API process, whose event loop it would block (the
  kernels hold the GIL), and the job, its trajectory and its links exist
  as for an asynchronous run (``Content-Location`` names its results).

Otherwise (over the limit, no worker, a process that only runs
asynchronously, or a wait that timed out) the job is queued and the answer
is 201 with ``Location`` and a statusInfo whose ``message`` says why it did
not run synchronously; no ``Preference-Applied`` header is sent.

Results documents are keyed by the output ids each process declares
(:mod:`.outputs`); an execute request's ``outputs`` member may name some of
them (others are a 422) and a synchronous answer then holds only those.
An ``Idempotency-Key`` header makes a retry of the same request return the
same job instead of a second one.

The body is read and checked here, not by FastAPI: :mod:`.body` parses it
(an unparseable body is a 400 problem) and the process's execute request
(:func:`execution_model`: ``inputs`` typed by the process's model) validates
it in pydantic's strict JSON mode, so ``"N": "50"`` or ``"N": true`` is a
422 naming ``inputs.N``. Then the process's limits (413) and, for fit-law,
its references (unknown job ids, 422) are checked: nothing is queued before
all of that passed. The OpenAPI document (``api/openapi.py``) shows one
execution path per process with that process's request schema.

Long module: an execute request's path (its checks, the choice between a
queued and a synchronous answer, the inline run) reads in order here.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from typing import Any, Literal

from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse, Response
from floclab.service.processes import PROCESSES, InputError, LimitError, Process, execute_inline
from floclab.service.store.records import JobRecord, Submission
from floclab.service.web import html, problems
from floclab.service.web.api import body
from floclab.service.web.api.deps import ProcessDep, ProcessIdPath, find_process, in_inline_thread
from floclab.service.web.api.jobs import json_bytes, require_successful, status_document
from floclab.service.web.api.links import job_href, process_links
from floclab.service.web.api.models import (
    InputDescription,
    Link,
    ProcessDescription,
    ProcessList,
    ProcessSummary,
    StatusInfo,
)
from floclab.service.web.api.outputs import (
    document,
    output_schema,
    results_document,
    unknown_outputs,
)
from pydantic import BaseModel, ConfigDict, Field, ValidationError, create_model
from pydantic_core import to_json

router = APIRouter(tags=["processes"])

PROBLEMS: dict[int | str, dict[str, Any]] = {
    404: {"model": problems.ProblemDocument, "description": "no such process"},
    413: {
        "model": problems.ProblemDocument,
        "description": "over a configured limit (body, particles, steps, output frames, sweep runs)",
    },
    422: {"model": problems.ProblemDocument, "description": "invalid inputs, each bad field named"},
}


JobControl = Literal["sync-execute", "async-execute", "dismiss"]


def job_control(process: Process) -> list[JobControl]:
    """How the process runs: the first mode is the one used without a Prefer header."""
    modes: list[JobControl]
    if process.inline:
        modes = ["sync-execute", "async-execute"]
    elif process.cost is not None:
        modes = ["async-execute", "sync-execute"]
    else:
        modes = ["async-execute"]
    return [*modes, "dismiss"]


def _summary(process: Process) -> ProcessSummary:
    return ProcessSummary(
        id=process.id,
        title=process.title,
        description=process.description,
        version=process.version,
        jobControlOptions=job_control(process),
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
    outputs = {
        name: InputDescription(
            title=spec["title"], description=spec["description"] or None, schema_=spec["schema"]
        )
        for name, spec in output_schema(process).items()
    }
    return ProcessDescription(
        **_summary(process).model_dump(), inputs=inputs, outputs=outputs, inputSchema=schema
    )


@router.get(
    "/processes",
    response_model=ProcessList,
    summary="List the processes (HTML for a browser, ?f=html)",
    responses={200: {"content": html.HTML_RESPONSE}},
)
def list_processes(request: Request):
    listing = ProcessList(
        processes=[_summary(p) for p in PROCESSES.values() if p.available],
        links=[
            Link(href="/processes", rel="self", type="application/json"),
            Link(href="/processes?f=html", rel="alternate", type="text/html", title="as HTML"),
        ],
    )
    return html.processes_page(request, listing.processes) if html.wants_html(request) else listing


@router.get(
    "/processes/{process_id}",
    response_model=ProcessDescription,
    response_model_by_alias=True,
    summary="Describe a process: its inputs and the outputs it returns",
    responses={404: PROBLEMS[404], 200: {"content": html.HTML_RESPONSE}},
)
def describe_process(request: Request, process: ProcessDep):
    description = _describe(process)
    if html.wants_html(request):
        return html.process_page(request, description)
    return description


@dataclasses.dataclass
class Execution:
    """A validated execute request: the inputs to store and the outputs asked for."""

    inputs: dict[str, Any]
    model: Any  # the inputs as the process's pydantic model
    outputs: list[str] | None


def execution_model(process: Process) -> type[BaseModel]:
    """The execute request of one process (OGC's ``execute.yaml``, ``inputs``
    typed by the process's input model); its name is the OpenAPI component's."""
    return _execution_model(process.id, process.inputs_model)


#: OGC's ``response`` member of an execute request
ResponseMode = Literal["raw", "document"]


@functools.cache
def _execution_model(process_id: str, inputs_model: type[BaseModel]) -> type[BaseModel]:
    name = "".join(part.capitalize() for part in process_id.replace("_", "-").split("-"))
    return create_model(
        f"{name}Execution",
        __config__=ConfigDict(extra="forbid"),
        __doc__=f"Body of POST /processes/{process_id}/execution.",
        inputs=(inputs_model, Field(description=f"the inputs of {process_id}")),
        outputs=(
            dict[str, Any] | None,
            Field(
                None,
                description="output ids to return (keys; values are ignored): a synchronous "
                "answer holds only these; an id the process does not declare is a 422. "
                "Without it, all",
            ),
        ),
        response=(
            ResponseMode | None,
            Field(None, description="accepted; the answer is always a results document"),
        ),
        subscriber=(
            dict[str, Any] | None,
            Field(None, description="accepted and ignored (no callbacks)"),
        ),
    )


def checked_inputs(process: Process, raw: bytes, settings, store) -> Execution:
    """The inputs of an execute request body, parsed, validated and within the limits.

    400 for a body that is not JSON (:func:`body.parse_json`); 422 naming each
    bad field (``inputs.D: Input should be greater than or equal to 0.0001``,
    ``inputs.N: Input should be a valid integer``) and each output id the
    process does not declare; 413 for a job over a configured limit
    (LimitError). The inputs are kept as given (JSON), which is what the job
    stores.
    """
    document = body.parse_json(raw)
    body.check_finite(document)
    try:
        request = execution_model(process).model_validate_json(
            body.strict_json(document), strict=True
        )
    except ValidationError as exc:
        raise problems.invalid_input([dict(e) for e in exc.errors()]) from None
    request_outputs: dict[str, Any] | None = getattr(request, "outputs")  # noqa: B009
    unknown = unknown_outputs(process, request_outputs)
    if unknown:
        raise problems.bad_inputs(
            f"outputs: {', '.join(unknown)} not among the outputs of {process.id} "
            f"({', '.join(process.outputs)})"
        )
    inputs: BaseModel = getattr(request, "inputs")  # noqa: B009 - a field of a dynamic model
    try:
        process.check_limits(inputs, settings)
    except (LimitError, InputError):
        raise  # a 413, or a 422 naming each field (problems.MAPPING)
    except (ValueError, ArithmeticError) as exc:  # e.g. a sweep point whose scene is impossible
        raise problems.bad_inputs(str(exc)) from None
    process.check_references(inputs, store)  # InputError: a 422 naming each reference
    return Execution(
        inputs=inputs.model_dump(mode="json", exclude_unset=True),
        model=inputs,
        outputs=list(request_outputs) if request_outputs else None,
    )


def _preferences(prefer: str | None) -> set[str]:
    return {t.strip().lower() for t in (prefer or "").split(",") if t.strip()}


#: bodies up to this size are checked on the event loop (CPU only, well under a
#: millisecond); larger ones, and checks that read the store, go to the thread pool
INLINE_CHECK_BYTES = 16_384


async def validated_inputs(request: Request, process: Process) -> Execution:
    """The checked inputs of the request (see :func:`checked_inputs`).

    Inputs a process declares heavy to check (``heavy_inputs``: a sweep's
    limits expand every scene) or a large body are checked in the thread
    pool; anything else on the event loop (a thread hop would cost more than
    the check), and then the references a process looks up in the store
    (fit-law's jobs, predict's stored law or calibration) in the pool.
    predict with the paper's law and its shipped calibration reads nothing
    (``Process.needs_store``) and never leaves the event loop.
    """
    state = request.app.state
    raw = await request.body()
    if process.heavy_inputs or len(raw) > INLINE_CHECK_BYTES:
        return await run_in_threadpool(checked_inputs, process, raw, state.settings, state.store)
    execution = checked_inputs(process, raw, state.settings, None)  # no store: no references
    if process.references is not None and process.needs_store(execution.inputs):
        await run_in_threadpool(process.check_references, execution.model, state.store)
    return execution


def wants_async(prefer: str | None) -> bool:
    return "respond-async" in _preferences(prefer)


def wants_sync(prefer: str | None) -> bool:
    return "respond-sync" in _preferences(prefer)


def sync_refusal(process: Process, execution: Execution, settings: Any) -> str | None:
    """Why this request cannot run synchronously, or None when it can."""
    if process.cost is None:
        return f"queued: {process.id} runs asynchronously only"
    cost = process.cost(execution.model)
    limit = settings.max_sync_particle_steps
    if cost > limit:
        return (
            f"queued: the run costs {cost:.0f} particle-steps (N x steps), over the "
            f"synchronous limit of {limit:.0f} (FLOCLAB_MAX_SYNC_PARTICLE_STEPS); "
            "follow Location"
        )
    if settings.workers == 0 and settings.executor != "dask":
        return "queued: this server has no worker process to run it synchronously"
    return None


#: the longest Idempotency-Key accepted (a longer one is a 422)
MAX_IDEMPOTENCY_KEY = 255

#: the request headers of an execution, as FastAPI's Header parameters declared them
EXECUTE_HEADERS: list[dict[str, Any]] = [
    {
        "description": "'respond-async' to queue a job, 'respond-sync' to wait for it",
        "in": "header",
        "name": "prefer",
        "required": False,
        "schema": {
            "anyOf": [{"type": "string"}, {"type": "null"}],
            "description": "'respond-async' to queue a job, 'respond-sync' to wait for it",
            "title": "Prefer",
        },
    },
    {
        "in": "header",
        "name": "idempotency-key",
        "required": False,
        "schema": {
            "anyOf": [{"maxLength": MAX_IDEMPOTENCY_KEY, "type": "string"}, {"type": "null"}],
            "title": "Idempotency-Key",
        },
    },
]


@router.post(
    "/processes/{process_id}/execution",
    openapi_extra={"parameters": EXECUTE_HEADERS},
    summary="Execute a process (queue a job; predict inline; a small simulate synchronously)",
    status_code=201,
    response_model=StatusInfo,
    responses={
        200: {
            "description": "results of a synchronous execution",
            "content": {"application/json": {"schema": {"type": "object"}}},
        },
        201: {"description": "job queued; Location points at it"},
        400: {
            "model": problems.ProblemDocument,
            "description": "the body is not JSON (not UTF-8, too deep, a huge integer...)",
        },
        **PROBLEMS,
        409: {
            "model": problems.ProblemDocument,
            "description": "Idempotency-Key reused for another request",
        },
    },
)
async def execute(request: Request, process_id: ProcessIdPath):
    # The body and the two headers are read here, not declared as a
    # dependency and Header parameters: FastAPI's dependency solving was
    # about a third of a synchronous predict's CPU. The headers are declared
    # in the OpenAPI document through openapi_extra (EXECUTE_HEADERS) and
    # checked as FastAPI checked them (MAX_IDEMPOTENCY_KEY).
    # The app's parts come from app.state rather than three more
    # dependencies, for the same reason. Blocking work (a stored law read
    # from the database, a submission's write, a synchronous wait) goes to
    # the thread pool, once; predict with the paper's law is CPU only and
    # runs here: a thread hop would cost a good part of it.
    # the process from the path here, not through a dependency (deps.find_process)
    process = find_process(process_id)
    execution = await validated_inputs(request, process)
    prefer = request.headers.get("prefer")
    idempotency_key = request.headers.get("idempotency-key")
    if idempotency_key is not None and len(idempotency_key) > MAX_IDEMPOTENCY_KEY:
        raise problems.invalid_input(
            [
                {
                    "loc": ("header", "idempotency-key"),
                    "msg": f"String should have at most {MAX_IDEMPOTENCY_KEY} characters",
                    "type": "string_too_long",
                }
            ]
        )
    state = request.app.state
    settings, store = state.settings, state.store
    if process.inline and not wants_async(prefer):
        if not process.needs_store(execution.inputs):
            outputs = run_inline(process, execution.inputs, settings, None)
        else:
            # one at a time on the app's inline thread (deps.inline_thread)
            outputs = await in_inline_thread(
                request, run_inline, process, execution.inputs, settings, store
            )
        return inline_results(process, outputs, execution.outputs, prefer)
    sync = wants_sync(prefer) and not wants_async(prefer)  # both asked: async wins
    refusal = sync_refusal(process, execution, settings) if sync else None
    record, created = await queue(state, process, execution, idempotency_key)
    headers = {"Idempotent-Replayed": "true"} if not created else {}
    if sync and refusal is None:
        done = await run_in_threadpool(wait_for, store, record.id, settings.sync_timeout_seconds)
        if done is not None and done.terminal:
            require_successful(done)  # a failed or dismissed run: its problem (409, 410)
            headers["Preference-Applied"] = "respond-sync"
            headers["Content-Location"] = f"{job_href(record.id)}/results"
            base_url = str(request.base_url)  # the links of its files are absolute
            return JSONResponse(
                results_document(done, process, base_url, execution.outputs), headers=headers
            )
        record = done or record
        refusal = (
            f"still {record.status} after {settings.sync_timeout_seconds:g} s "
            "(the synchronous wait): follow Location"
        )
    return queued_answer(record, headers, prefer, refusal)


async def queue(
    state: Any, process: Process, execution: Execution, idempotency_key: str | None
) -> tuple[JobRecord, bool]:
    """Queue the job of a checked execution: ``(record, created)`` once it is committed,
    with the other submissions waiting for the write thread (:mod:`.submissions`)."""
    submission = Submission(process.id, execution.inputs, idempotency_key=idempotency_key)
    return await state.submissions.submit(submission)


def queued_answer(
    record: JobRecord, headers: dict[str, str], prefer: str | None, refusal: str | None = None
) -> Response:
    """The 201 of a queued job: ``Location``, its statusInfo, and ``refusal`` (why it did
    not run synchronously) as the message when there is one."""
    headers["Location"] = job_href(record.id)
    if wants_async(prefer):
        headers["Preference-Applied"] = "respond-async"
    info = status_document(record)
    if refusal is not None:
        info["message"] = refusal
    return json_bytes(info, 201, headers)


def inline_results(
    process: Process, outputs: dict[str, Any], selected: list[str] | None, prefer: str | None
) -> Response:
    """The 200 answer of a synchronous run without a job (predict): its results
    document, ``Preference-Applied: respond-sync`` when that was asked for.

    Without a job there are no file links, hence no base URL to build."""
    headers = {"Preference-Applied": "respond-sync"} if wants_sync(prefer) else {}
    doc = document(process, outputs, None, "", selected)
    content = None
    if len(doc) == len(outputs):
        # the document holds every output: its serialization is the finiteness check
        # (a non-finite float is written as a NaN or Infinity token) and the answer
        content = to_json(doc, inf_nan_mode="constants")
    if content is None or b"NaN" in content or b"Infinity" in content:
        # a selection of the outputs, or a token that may be only inside a string:
        # every output checked (the 422 names the first bad one), then the answer
        check_finite_outputs(outputs)
        content = to_json(doc, inf_nan_mode="null")
    return Response(content, headers=headers, media_type="application/json")


#: how often a synchronous request looks at its job [s]
SYNC_POLL_SECONDS = 0.05


def wait_for(store: Any, job_id: str, timeout: float):
    """The job once it is final, or its latest record after ``timeout`` seconds.

    Runs in the thread pool (``execute`` sends it there), so the event loop
    keeps serving other requests meanwhile.
    """
    deadline = time.monotonic() + timeout
    while True:
        record = store.get(job_id)
        if record is None or record.terminal or time.monotonic() >= deadline:
            return record
        time.sleep(SYNC_POLL_SECONDS)


def run_inline(process: Process, inputs: dict[str, Any], settings, store) -> Any:
    """A synchronous execution: the process's outputs, or a 422 naming what is wrong
    (their finiteness is checked by :func:`inline_results`, on its serialization)."""
    try:
        # processes return JSON-safe dicts (see processes/base.py): no jsonable_encoder pass
        return execute_inline(process.id, inputs, data_dir=settings.data_dir, store=store)
    except ValueError as exc:  # raised by the law for inputs it cannot evaluate
        raise problems.bad_inputs(str(exc)) from None


def check_finite_outputs(outputs: Any) -> None:
    """A 422 naming the first output that is not finite (JSON has no inf or NaN)."""
    where = body.non_finite(outputs)
    if where is not None:  # JSON has no inf/NaN: the law cannot be evaluated there
        field = ".".join(str(part) for part in where)
        raise problems.bad_inputs(
            f"the outputs are not finite at these inputs ({field} = {_at(outputs, where)}); "
            "the law does not extend this far"
        )


def _at(value: Any, path: tuple) -> Any:
    for part in path:
        value = value[part]
    return value
