"""RFC 9457 problem details: every error the API returns is ``application/problem+json``.

A route never builds an error response itself; it raises :class:`Problem`
(or one of the named helpers below) and the handlers installed by
:func:`install` turn it, FastAPI's request validation errors, the back
half's :class:`~floclab.service.processes.LimitError` and any unexpected
exception into a problem document::

    {"type": ".../no-such-job", "title": "No such job", "status": 404,
     "detail": "there is no job 'abc'", "instance": "/jobs/abc"}

Validation problems (422) add ``errors``: one entry per bad field, with its
dotted path (``inputs.D``) and the reason. Limit problems (413: the body,
or the job's particles, steps, output frames or sweep runs) add ``limit``:
the name of the limit, the value asked and the maximum. The ``type`` URIs of the
OGC API - Processes exceptions are used where the standard names one.
"""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field
from starlette.exceptions import HTTPException as StarletteHTTPException

log = logging.getLogger(__name__)

MEDIA_TYPE = "application/problem+json"

OGC = "http://www.opengis.net/def/exceptions/ogcapi-processes-1/1.0"
NO_SUCH_PROCESS = f"{OGC}/no-such-process"
NO_SUCH_JOB = f"{OGC}/no-such-job"
RESULT_NOT_READY = f"{OGC}/result-not-ready"
#: floclab's own problem types (relative references, documented in docs/api.md)
INVALID_INPUT = "/problems/invalid-input"
LIMIT_EXCEEDED = "/problems/limit-exceeded"
UNAUTHORIZED = "/problems/unauthorized"
JOB_FAILED = "/problems/job-failed"
JOB_DISMISSED = "/problems/job-dismissed"
NOT_FOUND = "/problems/not-found"


class FieldError(BaseModel):
    """One bad field of a request: where it is and what is wrong with it."""

    field: str = Field(description="dotted path of the field in the request, e.g. inputs.D")
    message: str
    type: str = Field(description="pydantic error type, e.g. greater_than")


class ProblemDocument(BaseModel):
    """The RFC 9457 body (response model of the error responses in the OpenAPI)."""

    model_config = ConfigDict(extra="allow")

    type: str = "about:blank"
    title: str
    status: int
    detail: str | None = None
    instance: str | None = None
    errors: list[FieldError] | None = None
    limit: dict[str, Any] | None = None


class Problem(Exception):
    """Raise anywhere below a route to answer with a problem document."""

    def __init__(
        self,
        status: int,
        title: str,
        detail: str | None = None,
        *,
        type: str = "about:blank",
        headers: dict[str, str] | None = None,
        **extensions: Any,
    ):
        super().__init__(detail or title)
        self.status = status
        self.title = title
        self.detail = detail
        self.type = type
        self.headers = headers or {}
        self.extensions = extensions

    def body(self, instance: str | None = None) -> dict[str, Any]:
        doc = {"type": self.type, "title": self.title, "status": self.status}
        if self.detail:
            doc["detail"] = self.detail
        if instance:
            doc["instance"] = instance
        doc.update({k: v for k, v in self.extensions.items() if v is not None})
        return doc


def no_such_job(job_id: str) -> Problem:
    return Problem(404, "No such job", f"there is no job {job_id!r}", type=NO_SUCH_JOB)


def no_such_process(process_id: str, known: list[str]) -> Problem:
    return Problem(
        404,
        "No such process",
        f"there is no process {process_id!r}; the processes are {', '.join(known)}",
        type=NO_SUCH_PROCESS,
    )


def not_found(detail: str) -> Problem:
    return Problem(404, "Not found", detail, type=NOT_FOUND)


def field_errors(errors: list[dict], *, skip: tuple[str, ...] = ("body",)) -> list[FieldError]:
    """pydantic's ``errors()`` as FieldErrors (``loc`` joined by dots, pydantic's
    "Value error, " prefix dropped so the validator's own sentence shows)."""
    out = []
    for err in errors:
        loc = [str(part) for part in err.get("loc", ()) if str(part) not in skip]
        message = str(err.get("msg", "invalid"))
        message = message.removeprefix("Value error, ").removeprefix("Assertion failed, ")
        out.append(
            FieldError(field=".".join(loc) or "(body)", message=message, type=err.get("type", ""))
        )
    return out


def invalid_input(errors: list[dict]) -> Problem:
    fields = field_errors(errors)
    summary = "; ".join(f"{e.field}: {e.message}" for e in fields)
    return Problem(
        422,
        "Invalid input",
        summary,
        type=INVALID_INPUT,
        errors=[e.model_dump() for e in fields],
    )


def limit_exceeded(status: int, detail: str, limit: dict[str, Any]) -> Problem:
    return Problem(status, "Limit exceeded", detail, type=LIMIT_EXCEEDED, limit=limit)


def response(problem: Problem, instance: str | None = None) -> JSONResponse:
    return JSONResponse(
        problem.body(instance),
        status_code=problem.status,
        media_type=MEDIA_TYPE,
        headers=problem.headers,
    )


def _limit_problem(exc) -> Problem:
    """A LimitError (a job larger than the configured limits) as a 413 naming the
    limit, the value asked and the maximum, like an oversized body."""
    limit = {"name": exc.limit, "value": exc.value, "maximum": exc.maximum}
    return limit_exceeded(
        413, f"{exc}; ask the operator to raise FLOCLAB_{exc.limit.upper()}", limit
    )


def install(app: FastAPI) -> None:
    """Register the handlers that turn every error into problem+json."""

    @app.exception_handler(Problem)
    async def _problem(request: Request, exc: Problem):
        return response(exc, request.url.path)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError):
        return response(invalid_input(list(exc.errors())), request.url.path)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException):
        titles = {404: "Not found", 405: "Method not allowed", 401: "Unauthorized"}
        problem = Problem(
            exc.status_code,
            titles.get(exc.status_code, "HTTP error"),
            str(exc.detail) if exc.detail else None,
            headers=dict(exc.headers or {}),
        )
        return response(problem, request.url.path)

    from .processes import LimitError

    @app.exception_handler(LimitError)
    async def _limit(request: Request, exc: LimitError):
        return response(_limit_problem(exc), request.url.path)

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception):
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        problem = Problem(500, "Internal server error", f"{type(exc).__name__}: {exc}")
        return response(problem, request.url.path)
