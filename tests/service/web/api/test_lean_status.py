"""The lean status path answers ``GET /jobs/{id}`` exactly as the route does.

:class:`~floclab.service.web.api.lean_status.LeanStatus` answers a plain
status request before FastAPI routes it. Every request here goes to one app
twice, with its lean paths and without them (``app.lean`` set aside: the
whole stack, the route), on the same store: status, headers (in order) and
body must be the same bytes, for jobs of every process and state (a
working service's history, a sweep and its runs, a queued job), missing
jobs, ids the route does not match, HEAD, query strings, Accept headers
that ask for HTML or JSON, and reads guarded by the token. A spy records
which requests the lean path answered itself, so that a test where it never
did (or always did) fails.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import pytest

with warnings.catch_warnings():
    warnings.simplefilter("ignore")  # starlette's note about httpx2
    from fastapi.testclient import TestClient

from floclab.service.bench.api import fill_history
from floclab.service.settings import Settings
from floclab.service.web.api.lean_status import LeanStatus
from floclab.service.web.app import create_app

TOKEN = "s3cret"
SCENE = {"inputs": {"kind": "binary", "t_end": 0.05}}


class Both:
    """One app, asked with its lean paths and without them."""

    def __init__(self, root: Path, **overrides):
        settings = Settings(data_dir=root / "data", workers=0, **overrides)
        self.client = TestClient(create_app(settings))

    def __enter__(self) -> Both:
        self.client.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self.client.__exit__(*exc)

    def get(self, path: str, method: str = "GET", **headers: str):
        app = self.client.app
        lean = self.client.request(method, path, headers=headers, follow_redirects=False)
        kept, app.lean = app.lean, None
        try:
            full = self.client.request(method, path, headers=headers, follow_redirects=False)
        finally:
            app.lean = kept
        assert _bytes(lean) == _bytes(full), path
        return lean


def _bytes(response):
    return response.status_code, response.headers.raw, response.content


@pytest.fixture
def answered(monkeypatch):
    """For each request, whether the lean status path answered it itself."""
    seen: list[bool] = []
    call = LeanStatus.__call__

    async def spy(self, scope, receive, send):
        inner, handed = self.app, False

        async def app(*args):
            nonlocal handed
            handed = True
            await inner(*args)

        self.app = app  # TestClient sends one request at a time
        try:
            await call(self, scope, receive, send)
        finally:
            self.app = inner
        seen.append(not handed)

    monkeypatch.setattr(LeanStatus, "__call__", spy)
    return seen


@pytest.fixture(scope="module")
def history(tmp_path_factory):
    root = tmp_path_factory.mktemp("status")
    with Both(root) as both:
        store = both.client.app.state.store
        fill_history(f"sqlite:///{root / 'data' / 'floclab.sqlite'}", 60, sweep_runs=12)
        queued = both.client.post(
            "/processes/simulate/execution", json=SCENE, headers={"Prefer": "respond-async"}
        )
        assert queued.status_code == 201
        yield both, [job.id for job in store.page(limit=100).jobs]


def test_every_kind_of_job_is_answered_by_the_lean_path(history, answered):
    both, ids = history
    documents = [both.get(f"/jobs/{job_id}").json() for job_id in ids]
    assert answered == [True] * len(ids)
    kinds = {(d["processID"], d["status"], "parentID" in d) for d in documents}
    assert len(ids) == 61 and len(kinds) >= 5  # a history of many processes and states
    assert {"simulate", "sweep"} <= {d["processID"] for d in documents}


def test_json_accept_headers_are_answered_by_the_lean_path(history, answered):
    both, ids = history
    for accept in ("application/json", "*/*", "text/html;q=0.5, application/json", "text/plain"):
        assert both.get(f"/jobs/{ids[0]}", accept=accept).status_code == 200
    assert answered == [True] * 4


def test_what_the_lean_path_hands_on(history, answered):
    both, ids = history
    job = ids[0]
    cases = [
        (f"/jobs/{job}", "GET", {"accept": "text/html"}, 200),  # the report's page
        (f"/jobs/{job}", "GET", {"accept": "text/html, application/json"}, 200),
        (f"/jobs/{job}?f=html", "GET", {}, 200),
        (f"/jobs/{job}?f=json", "GET", {}, 200),
        (f"/jobs/{job}", "HEAD", {}, 200),
        (f"/jobs/{job}/", "GET", {}, 307),  # the router's redirect
        ("/jobs/no-such-job", "GET", {}, 404),
        ("/jobs/", "GET", {}, 307),
        (f"/jobs/{job}/results", "GET", {}, None),
    ]
    for path, method, headers, status in cases:
        r = both.get(path, method, **headers)
        assert status is None or r.status_code == status, (path, r.status_code)
    assert answered == [False] * len(cases)


def test_a_locked_database_is_the_routes(history, answered, monkeypatch):
    """A lookup that would wait (WAL recovery) is handed on: the route waits in a thread."""
    import sqlite3

    both, ids = history
    store = both.client.app.state.store

    def locked(job_id):
        raise sqlite3.OperationalError("database is locked")

    monkeypatch.setattr(store, "get_nowait", locked)
    assert both.get(f"/jobs/{ids[0]}").status_code == 200
    assert answered == [False]


def test_guarded_reads_are_the_routes(tmp_path, answered):
    """With protect_reads the write guard decides: the lean path takes nothing."""
    with Both(tmp_path, api_token=TOKEN, protect_reads=True) as both:
        auth = {"authorization": f"Bearer {TOKEN}"}
        job = both.client.post(
            "/processes/simulate/execution",
            json=SCENE,
            headers={**auth, "Prefer": "respond-async"},
        ).json()["jobID"]
        answered.clear()
        assert both.get(f"/jobs/{job}").status_code == 401
        assert both.get(f"/jobs/{job}", **auth).status_code == 200
        assert answered == [False, False]
    with Both(tmp_path / "writes", api_token=TOKEN) as both:  # reads open: taken
        job = both.client.post(
            "/processes/simulate/execution",
            json=SCENE,
            headers={"authorization": f"Bearer {TOKEN}", "Prefer": "respond-async"},
        ).json()["jobID"]
        answered.clear()
        assert both.get(f"/jobs/{job}").status_code == 200
        assert answered == [True]


def test_an_app_with_a_root_path_hands_status_on(tmp_path, answered):
    app = create_app(Settings(data_dir=tmp_path / "data", workers=0))
    app.root_path = "/floclab"
    with TestClient(app) as client:
        job = client.post(
            "/processes/simulate/execution", json=SCENE, headers={"Prefer": "respond-async"}
        ).json()["jobID"]
        answered.clear()
        r = client.get(f"/jobs/{job}")
    assert r.status_code == 200 and r.json()["jobID"] == job
    assert answered and not any(answered)
