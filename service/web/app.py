"""The FastAPI application: factory and lifespan.

``create_app(settings)`` wires the pieces together; nothing happens at
import time. At start the lifespan runs the start-up every serving mode
runs (:class:`.startup.JobHost`: migrations, the job store, the paper's and
the shipped laws, the default calibrations, the reconciler, the executor:
local worker processes, none with ``workers=0``, e.g. in tests that only
exercise HTTP, or Dask); at shutdown it stops them (running jobs go back to
the queue) and closes the store. An API process of a multi-process service
(:func:`create_api_app`, ``--web-workers N``) only opens the store: its
manager (:mod:`.multiprocess`) runs that start-up. Follow a request from
here: ``web/api/processes.py`` queues a job in ``store/jobs.py`` through
``executors/base.py``, a worker of ``executors/local.py`` claims it and runs
``processes/`` (one module per process), which calls the engine. Errors
become problem+json in one place, ``web/problems.py``.
"""

from __future__ import annotations

import logging
import time
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI
from floclab.service import __version__
from floclab.service.executors.supervised import SupervisedExecutor
from floclab.service.settings import Settings, get_settings
from floclab.service.store.jobs import JobStore
from floclab.service.web import auth, problems
from floclab.service.web.api import (
    calibrations,
    docs,
    jobs,
    landing,
    laws,
    openapi,
    processes,
    sweeps,
)
from floclab.service.web.api.body_limit import BodySizeLimit
from floclab.service.web.api.deps import inline_thread, store_threads
from floclab.service.web.api.lean_execution import LeanExecution
from floclab.service.web.api.lean_status import LeanStatus
from floclab.service.web.api.methods import HeadAndOptions
from floclab.service.web.api.submissions import SubmissionBatcher
from floclab.service.web.auth import WriteGuard
from floclab.service.web.report import router as report_router
from floclab.service.web.sse import JobWatcher
from floclab.service.web.startup import JobHost
from starlette.types import ASGIApp, Receive, Scope, Send


@asynccontextmanager
async def lifespan(app: FastAPI):
    settings: Settings = app.state.settings
    host = None
    if app.state.run_jobs:  # the start-up of every serving mode (startup.py)
        host = JobHost.start(settings)
        store, executor = host.store, host.executor
    else:  # an API process of a multi-process service: its manager runs the jobs
        store = JobStore.from_settings(settings)
        executor = SupervisedExecutor(settings, store).start()
    watcher = JobWatcher(store)
    app.state.store, app.state.executor, app.state.watcher = store, executor, watcher
    app.state.guard = executor.guard  # the data folder's presence and room
    app.state.read_threads, app.state.write_thread = store_threads()
    app.state.inline_thread = inline_thread()
    app.state.submissions = SubmissionBatcher(app.state.write_thread, executor)
    app.state.reconciler = host.reconciler if host is not None else None
    try:
        yield
    finally:
        watcher.close()
        app.state.read_threads.shutdown(wait=True)
        app.state.write_thread.shutdown(wait=True)
        app.state.inline_thread.shutdown(wait=True)
        if host is not None:
            host.stop()
        else:
            executor.shutdown()
            store.close()


class FloclabApp(FastAPI):
    """FastAPI with the lean paths in front of all of its layers.

    A plain synchronous predict or submission (api/lean_execution.py) and a
    plain ``GET /jobs/{id}`` (api/lean_status.py) are answered by
    :attr:`lean` before FastAPI's own ``__call__`` (its telemetry check),
    Starlette's, its error and body-limit middleware and ours run: in a
    profile of uvicorn answering predicts at one connection, those layers
    held 19 % of the event loop's samples. Everything else, and
    whatever the lean path hands on, goes through the whole app
    (:meth:`full_stack`). ``lean = None`` (as ``create_app(lean_path=False)``
    builds it): every request takes the route.

    Middleware a deployer adds after :func:`create_app` (CORS, compression,
    instrumentation) must see every answer, and the lean path's answers do
    not pass through the middleware stack: adding one turns the lean path off
    (:meth:`add_middleware`), so the app stays correct, only slower.
    """

    lean: ASGIApp | None = None

    def add_middleware(self, middleware_class: Any, *args: Any, **kwargs: Any) -> None:
        super().add_middleware(middleware_class, *args, **kwargs)
        if self.lean is not None:  # set by create_app after the app's own middleware
            logging.getLogger(__name__).info(
                "middleware %s added after create_app: the lean execution path is off",
                getattr(middleware_class, "__name__", middleware_class),
            )
            self.lean = None

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and await storage_gate(self, scope, receive, send):
            return
        if self.lean is None:
            await super().__call__(scope, receive, send)
        else:
            await self.lean(scope, receive, send)

    async def full_stack(self, scope: Scope, receive: Receive, send: Send) -> None:
        """The app as FastAPI serves it, every layer included."""
        await super().__call__(scope, receive, send)


#: paths that answer without the data folder (probes, the API's description)
NEEDS_NO_DATA = frozenset(
    {"/health", "/", "/conformance", "/openapi.json", "/docs", "/redoc", "/api"}
)


async def storage_gate(app: FastAPI, scope: Scope, receive: Receive, send: Send) -> bool:
    """Answer 503 (problem+json, Retry-After) while the data folder is gone or not the
    one the service started with, instead of reading or writing whatever now sits
    at its path; True when it answered. ``/health`` and the API's description
    stay open. The folder is looked at every half second at most (StorageGuard)."""
    guard = getattr(app.state, "guard", None)
    path = scope["path"]
    if guard is None or path in NEEDS_NO_DATA or path.startswith(docs.ASSETS + "/"):
        return False
    trouble = guard.unavailable_recently(time.monotonic())
    if trouble is None:
        return False
    problem = problems.from_exception(trouble)
    await problems.response(problem, scope["path"])(scope, receive, send)
    return True


def create_app(
    settings: Settings | None = None, *, run_jobs: bool = True, lean_path: bool = True
) -> FloclabApp:
    """A new application for ``settings`` (default: from FLOCLAB_* variables).

    ``run_jobs=False``: an API process of a multi-process service, whose
    jobs (and migrations) another process looks after. ``lean_path=False``:
    without the lean execution path (every execution through its route).
    """
    settings = settings or get_settings()
    app = FloclabApp(
        title="floclab",
        version=__version__,
        summary="Cohesive-sediment flocculation: simulations, sweeps, laws and predictions",
        description="OGC API - Processes (Part 1: Core) for the floclab engine. See docs/api.md.",
        lifespan=lifespan,
        docs_url=None,  # /docs and /redoc without a CDN: api/docs.py
        redoc_url=None,
    )
    app.state.settings = settings
    app.state.run_jobs = run_jobs
    app.state.store = None
    app.state.executor = None
    app.state.watcher = None
    app.state.reconciler = None
    app.state.guard = None
    app.state.read_threads = app.state.write_thread = app.state.submissions = None
    app.state.inline_thread = None

    problems.install(app)
    # innermost first: the token is checked after the body limit and before any route
    app.add_middleware(WriteGuard, router_app=app)
    app.add_middleware(BodySizeLimit, max_bytes=settings.max_upload_bytes)
    app.add_middleware(HeadAndOptions, router_app=app)
    if lean_path:
        # in front of everything: a plain synchronous predict or submission is
        # answered before any layer runs, or handed to them untouched (set after
        # the middleware above: a middleware added from now on turns it off)
        app.lean = LeanStatus(LeanExecution(app.full_stack, router_app=app), router_app=app)
    for module in (landing, processes, jobs, sweeps, laws, calibrations):
        app.include_router(module.router)
    app.include_router(report_router)
    app.include_router(auth.router)  # /login (FLOCLAB_PROTECT_READS)
    openapi.install(app)
    docs.install(app)
    return app


def create_api_app() -> FloclabApp:
    """The app of one API process of a multi-process service (uvicorn's factory;
    settings from FLOCLAB_*): its manager runs the jobs (:mod:`.multiprocess`)."""
    return create_app(get_settings(), run_jobs=False)
