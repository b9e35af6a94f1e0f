"""The two common executions, answered without FastAPI's routing.

A synchronous prediction with the paper's law is CPU work of a fraction of
a millisecond, a submission a checked scene and one insert; FastAPI's
routing, parameter solving, request object and the middleware around them
cost about as much again (docs/service-internals.md, "Performance").
:class:`LeanExecution` (pure ASGI, in front of the whole app: the app's
``__call__`` enters it before FastAPI's and Starlette's own layers, see
:class:`floclab.service.web.app.FloclabApp`) answers two cases itself, with the functions the execution route calls
(:mod:`.processes`), so its answers are the route's byte for byte;
``tests/service/web/api/test_lean_execution.py`` compares the two on many generated
requests:

* an **inline execution** (a process that declares ``inline``: predict;
  :func:`.processes.run_inline`, :func:`.processes.inline_results`) whose
  inputs read nothing from the store (``Process.needs_store``) and give a
  finite result;
* a **queued job** (:func:`.processes.queue`, :func:`.processes.queued_answer`):
  a process that is not answered synchronously (``Prefer: respond-async``, or
  an asynchronous process without ``Prefer: respond-sync``), checked on the
  event loop (inputs not declared ``heavy_inputs``, no references to look up
  in the store).

Both only for ``POST /processes/{id}/execution`` of an available process,
with a ``Content-Length`` within the upload limit and within
:data:`.processes.INLINE_CHECK_BYTES` (a larger body the route checks in a
thread), no ``Idempotency-Key`` (its replays and conflicts stay the
route's), the write token when one is configured, and inputs that pass
every check. Anything else, and any exception before a job is queued, goes
to the app unchanged, with the body read here replayed: every error, status
and header stays the route's own (the write guard's 401, the body limit's
413, each 400 and 422). Once a job is queued nothing is handed on (the job
would be queued twice): an error after that is answered by Starlette's
``ServerErrorMiddleware`` with the app's own error handler, as the app's
outermost layer would answer it (the problem document of a 500), and
raised on to the server, which logs it.

Standing in front of the app, the lean path also skips FastAPI's native
OpenTelemetry hooks (they trace nothing unless a tracer or meter provider
is configured); an app built with ``lean_path=False`` has every request go
through them.
"""

from __future__ import annotations

from typing import Any

from floclab.service.store.guard import StorageFull, StorageUnavailable
from floclab.service.web import problems
from floclab.service.web.api import processes
from floclab.service.web.auth import refusal
from starlette.middleware.errors import ServerErrorMiddleware
from starlette.responses import Response
from starlette.types import ASGIApp, Message, Receive, Scope, Send

PREFIX, SUFFIX = "/processes/", "/execution"
_HEADERS = frozenset({b"content-length", b"prefer", b"idempotency-key", b"authorization"})


def _process_id(scope: Scope) -> str | None:
    """The process of an execution path (as the route's ``{process_id}`` matches it)."""
    path = scope["path"]
    if not (path.startswith(PREFIX) and path.endswith(SUFFIX)):
        return None
    process_id = path[len(PREFIX) : -len(SUFFIX)]
    return process_id if process_id and "/" not in process_id else None


def _first_values(scope: Scope) -> dict[bytes, str]:
    """The first value of each header the lean path reads (as Starlette's ``Headers.get``)."""
    found: dict[bytes, str] = {}
    for name, value in scope["headers"]:
        if name in _HEADERS and name not in found:
            found[name] = value.decode("latin-1")
    return found


def _replay(messages: list[Message], receive: Receive) -> Receive:
    """``receive`` that first hands out ``messages`` (the body read here) again."""
    pending = list(messages)

    async def replayed() -> Message:
        if pending:
            return pending.pop(0)
        return await receive()

    return replayed


class LeanExecution:
    """Pure ASGI middleware: answer a plain synchronous predict or submission itself.

    ``router_app``: the FastAPI app (its state: settings, store threads,
    executor; the settings are read at each request as the write guard
    reads them)."""

    def __init__(self, app: ASGIApp, router_app) -> None:
        self.app = app
        self.router_app = router_app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        try:
            process = self._process(scope)
            headers = _first_values(scope) if process is not None else {}
            takes = process is not None and self._takes(process, headers)
        except Exception as exc:  # a bug here: answered as the app would answer it
            await self._server_error(exc, scope, receive, send)
            raise
        if not takes:
            await self.app(scope, receive, send)
            return
        assert process is not None
        messages: list[Message] = []
        chunks: list[bytes] = []
        while True:
            message = await receive()
            messages.append(message)
            if message["type"] != "http.request":  # the client left: the app's to handle
                await self.app(scope, _replay(messages, receive), send)
                return
            chunks.append(message.get("body", b""))
            if not message.get("more_body", False):
                break
        try:
            response = await self._answer(
                process, b"".join(chunks), headers.get(b"prefer"), scope["path"]
            )
        except Exception as exc:  # after the job was queued: never handed on
            await self._server_error(exc, scope, receive, send)
            raise
        if response is None:
            await self.app(scope, _replay(messages, receive), send)
            return
        await response(scope, receive, send)

    async def _server_error(self, exc: Exception, scope: Scope, receive: Receive, send: Send):
        """The answer of the app's outermost layer to ``exc``: Starlette's
        ServerErrorMiddleware with the handler the app registered for 500 or
        Exception (as ``Starlette.build_middleware_stack`` picks it); it re-raises."""
        handler = None
        for key, value in self.router_app.exception_handlers.items():
            if key in (500, Exception):
                handler = value

        async def failing(scope: Scope, receive: Receive, send: Send) -> None:
            raise exc

        errors = ServerErrorMiddleware(failing, handler=handler, debug=self.router_app.debug)
        try:
            await errors(scope, receive, send)
        except Exception as raised:
            if raised is not exc:
                raise

    async def _answer(
        self, process: processes.Process, raw: bytes, prefer: str | None, path: str = ""
    ) -> Response | None:
        """The route's answer to this body, or None when the route must answer it."""
        execution = self._checked(process, raw)
        if execution is None:
            return None
        if process.inline and not processes.wants_async(prefer):
            return self._inline(process, execution, prefer)
        try:
            record, _ = await processes.queue(self.router_app.state, process, execution, None)
        except (StorageFull, StorageUnavailable) as exc:  # refused, nothing queued
            # answered here as the route would (handing on would wait for a lock again)
            return problems.response(problems.from_exception(exc), path)
        # queued from here on: an exception is the app's 500, never a second job
        return processes.queued_answer(record, {}, prefer)

    def _process(self, scope: Scope) -> processes.Process | None:
        """The available process a POST to an execution path names, else None."""
        if scope["type"] != "http" or scope["method"] != "POST":
            return None
        if scope.get("root_path") or self.router_app.root_path:  # paths the route resolves
            return None
        process_id = _process_id(scope)
        process = processes.PROCESSES.get(process_id) if process_id else None
        return process if process is not None and process.available else None

    def _takes(self, process: processes.Process, headers: dict[bytes, str]) -> bool:
        """Whether the route would answer this request as one of the two plain cases
        (the body aside): see the module."""
        settings = self.router_app.state.settings
        length = headers.get(b"content-length", "")
        largest = min(processes.INLINE_CHECK_BYTES, settings.max_upload_bytes)
        if not (length.isascii() and length.isdigit() and int(length) <= largest):
            return False  # no length (chunked), a 413, or a body the route checks in a thread
        if b"idempotency-key" in headers:
            return False
        prefer = headers.get(b"prefer")
        if process.inline and not processes.wants_async(prefer):
            pass  # answered on the loop when its inputs read nothing (see _inline)
        elif process.heavy_inputs or process.references is not None:
            return False  # checked in a thread
        elif processes.wants_sync(prefer) and not processes.wants_async(prefer):
            return False  # a synchronous run: queued, then waited for
        token = settings.api_token
        return not token or refusal(token, headers.get(b"authorization")) is None

    def _checked(self, process: processes.Process, raw: bytes) -> processes.Execution | None:
        """The checked inputs, or None when the route must answer (a 4xx, or a bug)."""
        settings = self.router_app.state.settings
        try:
            return processes.checked_inputs(process, raw, settings, None)
        except Exception:
            return None

    def _inline(
        self, process: processes.Process, execution: processes.Execution, prefer: str | None
    ) -> Response | None:
        """The route's 200 answer, or None when the route must answer."""
        if process.needs_store(execution.inputs):
            return None  # a stored law or calibration: the route reads it in a thread
        settings = self.router_app.state.settings
        try:
            outputs: Any = processes.run_inline(process, execution.inputs, settings, None)
            return processes.inline_results(process, outputs, execution.outputs, prefer)
        except Exception:  # a 422 (a non-finite result), or a bug: the route answers it
            return None
