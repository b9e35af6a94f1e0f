"""A job's status, answered without FastAPI's routing.

``GET /jobs/{id}`` is what every client polls while its job runs. The route
(:func:`.jobs.get_status`) is one primary-key lookup and a small document,
and FastAPI's routing through the app's routers, Starlette's and FastAPI's
own middleware and ours around it (``HeadAndOptions``, ``BodySizeLimit``,
``WriteGuard``) cost more CPU than that (docs/service-internals.md,
"Performance"). :class:`LeanStatus` (pure ASGI, in front of the app beside
:class:`.lean_execution.LeanExecution`) answers the plain case itself with
the route's own functions (:func:`.deps.find_job`'s lookup,
:func:`.jobs.status_document`, :func:`.jobs.json_bytes`), so its answer is
the route's byte for byte (``tests/service/web/api/test_lean_status.py``
compares the two):

* ``GET`` (not ``HEAD``: ``HeadAndOptions`` answers that) of
  ``/jobs/{id}`` with an id holding no ``/``, no query string (``?f=html``
  and the like stay the route's), no root path;
* an ``Accept`` header, if any, under which the route answers JSON
  (:func:`floclab.service.web.html.wants_html` is false);
* reads open (no token, or ``protect_reads`` off: otherwise ``WriteGuard``
  decides);
* a store that reads a SQLite file on this machine (``reads_locally``) and
  the job found at once: a missing job (the 404 problem), a locked file
  (the route waits in a thread) or any exception go to the app, which
  answers them as before; nothing has been sent by then.
"""

from __future__ import annotations

from floclab.service.web import html
from floclab.service.web.api.jobs import json_bytes, status_document
from starlette.types import ASGIApp, Receive, Scope, Send

PREFIX = "/jobs/"


def _job_id(scope: Scope) -> str | None:
    """The job of a plain status request (see the module), else None."""
    if scope["type"] != "http" or scope["method"] != "GET":
        return None
    path = scope["path"]
    if not path.startswith(PREFIX) or scope.get("query_string") or scope.get("root_path"):
        return None
    job_id = path[len(PREFIX) :]
    return job_id if job_id and "/" not in job_id else None


def _wants_json(scope: Scope) -> bool:
    """Whether the route answers JSON to these headers (the first Accept, as
    Starlette's ``Headers.get`` reads it; no query string: checked before)."""
    for name, value in scope["headers"]:
        if name == b"accept":
            return not html.accepts_html(value.decode("latin-1"))
    return True


class LeanStatus:
    """Pure ASGI middleware: answer a plain ``GET /jobs/{id}`` itself.

    ``router_app``: the FastAPI app (its settings and store, read at each
    request as the route reads them)."""

    def __init__(self, app: ASGIApp, router_app) -> None:
        self.app = app
        self.router_app = router_app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        response = None
        try:
            job_id = _job_id(scope)
            if job_id is not None:
                response = self._answer(job_id, scope)
        except Exception:  # a locked file, a bug: the route answers (or raises) it
            response = None
        if response is None:
            await self.app(scope, receive, send)
            return
        await response(scope, receive, send)

    def _answer(self, job_id: str, scope: Scope):
        state = self.router_app.state
        settings, store = state.settings, state.store
        if store is None or not store.reads_locally:
            return None
        if settings.api_token and settings.protect_reads:
            return None
        if self.router_app.root_path or not _wants_json(scope):
            return None
        record = store.get_nowait(job_id)  # sqlite3.OperationalError: the route's
        if record is None:
            return None  # the route's 404 problem
        return json_bytes(status_document(record))
