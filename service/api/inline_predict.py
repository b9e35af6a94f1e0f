"""The plain synchronous predict, answered without FastAPI's routing.

A synchronous prediction with the paper's law is CPU work of a fraction of
a millisecond, and FastAPI's routing, parameter solving, request object and
the middleware around them cost about as much again. :class:`InlinePredict`
(pure ASGI middleware, the outermost of the app's) answers the common case
itself, with the same functions the execution route calls
(:func:`.processes.checked_inputs`, :func:`.processes.run_inline`,
:func:`.processes.inline_results`), so its answer is the route's byte for
byte; ``tests/service/test_inline_predict.py`` compares the two on many
generated requests.

It takes only a request that the route would answer 200 from the event loop:
``POST /processes/predict/execution`` (the built-in predict), a
``Content-Length`` within the upload limit and within
:data:`.processes.INLINE_CHECK_BYTES` (a larger body the route checks in a
thread), no
``Prefer: respond-async``, no ``Idempotency-Key``, the write token when one
is configured, inputs that pass every check and read nothing from the store
(:func:`.processes.reads_nothing`), and a finite result. Anything else, and
any exception on the way, goes to the app unchanged, with the body it read
replayed: every error, status and header stays the route's own (the 401 of
the write guard, the 413 of the body limit, each 400 and 422).
"""

from __future__ import annotations

from typing import Any

from starlette.responses import Response
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from ..auth import refusal
from ..processes import predict as predict_process
from . import processes

#: the one path answered here (``scope["path"]``, as the router matches it)
PATH = "/processes/predict/execution"


def _first_values(scope: Scope, names: frozenset[bytes]) -> dict[bytes, str]:
    """The first value of each header of ``names`` (as Starlette's ``Headers.get``)."""
    found: dict[bytes, str] = {}
    for name, value in scope["headers"]:
        if name in names and name not in found:
            found[name] = value.decode("latin-1")
    return found


_HEADERS = frozenset({b"content-length", b"prefer", b"idempotency-key", b"authorization"})


def _replay(messages: list[Message], receive: Receive) -> Receive:
    """``receive`` that first hands out ``messages`` (the body read here) again."""
    pending = list(messages)

    async def replayed() -> Message:
        if pending:
            return pending.pop(0)
        return await receive()

    return replayed


class InlinePredict:
    """Pure ASGI middleware: answer a well-formed synchronous predict itself.

    ``router_app``: the FastAPI app (its settings, read at each request as
    the write guard reads them)."""

    def __init__(self, app: ASGIApp, router_app) -> None:
        self.app = app
        self.router_app = router_app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if (
            scope["type"] != "http"
            or scope["method"] != "POST"
            or scope["path"] != PATH
            or scope.get("root_path")
        ):
            await self.app(scope, receive, send)
            return
        headers = _first_values(scope, _HEADERS)
        if not self._takes(headers):
            await self.app(scope, receive, send)
            return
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
        response = self._answer(b"".join(chunks), headers.get(b"prefer"))
        if response is None:
            await self.app(scope, _replay(messages, receive), send)
            return
        await response(scope, receive, send)

    def _takes(self, headers: dict[bytes, str]) -> bool:
        """Whether the request's headers are those of the plain case (see the module)."""
        settings = self.router_app.state.settings
        length = headers.get(b"content-length", "")
        largest = min(processes.INLINE_CHECK_BYTES, settings.max_upload_bytes)
        if not (length.isdigit() and int(length) <= largest):
            return False  # no length (chunked), a 413, or a body the route checks in a thread
        if b"idempotency-key" in headers or processes.wants_async(headers.get(b"prefer")):
            return False
        token = settings.api_token
        return not token or refusal(token, headers.get(b"authorization")) is None

    def _answer(self, raw: bytes, prefer: str | None) -> Response | None:
        """The route's 200 answer to this body, or None when the route must answer."""
        process = processes.PROCESSES.get(predict_process.PROCESS.id)
        if process is not predict_process.PROCESS or not process.sync:  # replaced by a plugin
            return None
        settings = self.router_app.state.settings
        try:
            execution = processes.checked_inputs(process, raw, settings, None)
            if not processes.reads_nothing(process, execution.inputs):
                return None  # a stored law or calibration: the route reads it in a thread
            outputs: Any = processes.run_inline(process, execution.inputs, settings, None)
            return processes.inline_results(process, outputs, execution.outputs, prefer)
        except Exception:  # a 4xx problem (or a bug): the route answers it, as always
            return None
