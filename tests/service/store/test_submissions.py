"""Concurrent submissions are committed together, and each is answered after its commit.

The app's write thread hands the store every submission that arrived while
it committed the previous ones (``api/submissions.py``): here forty
concurrent requests, through the lean path and through the route (an
Idempotency-Key sends a request to the route), with a commit slowed down
so that they pile up. Each must get its own 201 and its own durable job,
in fewer transactions than requests; and a submission that fails fails
alone.
"""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path

import httpx
from floclab.service.executors.base import Executor
from floclab.service.settings import Settings
from floclab.service.store.jobs import JobStore
from floclab.service.web.app import create_app

SCENE = json.dumps({"inputs": {"kind": "binary", "t_end": 0.05}})


def _post_all(app, requests: list[dict]) -> list[httpx.Response]:
    async def run() -> list[httpx.Response]:
        async with app.router.lifespan_context(app):
            # a 500 is re-raised after its answer (for the server log): keep the answer
            transport = httpx.ASGITransport(app=app, raise_app_exceptions=False)
            async with httpx.AsyncClient(transport=transport, base_url="http://test") as client:
                return await asyncio.gather(
                    *(client.post("/processes/simulate/execution", **r) for r in requests)
                )

    return asyncio.run(run())


def test_concurrent_submissions_share_commits_and_each_gets_its_job(tmp_path: Path, monkeypatch):
    batches: list[int] = []
    submit_many = Executor.submit_many

    def slow(self, submissions):
        batches.append(len(submissions))
        time.sleep(0.02)  # a slow fsync: the others arrive meanwhile
        return submit_many(self, submissions)

    monkeypatch.setattr(Executor, "submit_many", slow)
    app = create_app(Settings(data_dir=tmp_path / "data", workers=0))
    requests = [
        {"content": SCENE, "headers": {"Idempotency-Key": f"k{i}"} if i % 4 == 0 else {}}
        for i in range(40)
    ]
    answers = _post_all(app, requests)
    assert [r.status_code for r in answers] == [201] * 40
    ids = {r.json()["jobID"] for r in answers}
    assert len(ids) == 40 and {r.headers["location"] for r in answers} == {
        f"/jobs/{i}" for i in ids
    }
    assert sum(batches) == 40 and len(batches) < 20, batches
    store = JobStore(app.state.settings.database_url)  # after the app stopped: committed
    try:
        assert {j.id for j in store.list_jobs(limit=100)[0]} == ids
    finally:
        store.close()


def test_a_submission_that_fails_fails_alone(tmp_path: Path, monkeypatch):
    submit_many = Executor.submit_many

    def one_bad(self, submissions):
        outcomes = submit_many(self, submissions[1:])
        time.sleep(0.02)
        return [RuntimeError("the disk is full"), *outcomes]  # the first of each batch

    monkeypatch.setattr(Executor, "submit_many", one_bad)
    app = create_app(Settings(data_dir=tmp_path / "data", workers=0))
    answers = _post_all(app, [{"content": SCENE}] * 10)
    statuses = sorted(r.status_code for r in answers)
    assert 500 in statuses and 201 in statuses
    problem = next(r for r in answers if r.status_code == 500).json()
    assert problem["type"] == "/problems/internal-error"
