"""Job lists flat in the history: query plans on indexes, keyset pages, cheap counts.

The plans are SQLite's own (EXPLAIN QUERY PLAN of the statements the store
really sends, captured as they run), on a database holding a few thousand
jobs so that the planner has a real choice. A list query may read an index
range (``SEARCH jobs USING INDEX``) or walk an index in order and stop after
``limit`` rows (``SCAN jobs USING INDEX`` with LIMIT); it must never scan
the table (``SCAN jobs``) or sort the matching rows (``USE TEMP B-TREE``),
the two things whose cost grows with the number of jobs stored.
"""

from __future__ import annotations

import datetime as dt
import threading

import pytest
from fastapi.testclient import TestClient
from floclab.service.bench.api import fill_history, parse_wrk
from floclab.service.settings import Settings
from floclab.service.store import db
from floclab.service.store.jobs import JobStore
from floclab.service.store.records import Cursor
from floclab.service.web.app import create_app
from sqlalchemy import event, insert, text

SWEEP_RUNS = 300


@pytest.fixture(scope="module")
def filled(tmp_path_factory):
    """A database with 3 000 finished jobs and one sweep of SWEEP_RUNS runs."""
    url = f"sqlite:///{tmp_path_factory.mktemp('plans') / 'jobs.sqlite'}"
    db.migrate(url)
    sweep = fill_history(url, SWEEP_RUNS + 1, sweep_runs=SWEEP_RUNS)
    fill_history(url, 3000)
    return url, sweep


@pytest.fixture(params=["sqlite3 reads", "sqlalchemy reads"])
def store(filled, request):
    """The store with its fast SQLite read path, and without it (any other database)."""
    store = JobStore(filled[0], sqlite3_paths=request.param == "sqlite3 reads")
    yield store
    store.close()


class Statements:
    """The SELECTs a store sends (through SQLAlchemy or its sqlite3 read path)."""

    def __init__(self, store):
        self.seen: list[tuple[str, tuple]] = []
        self.store = store
        event.listen(store.engine, "before_cursor_execute", self._log)
        if store.reads_locally:
            store._reads.trace(self._raw)

    def _log(self, conn, cursor, statement, parameters, context, executemany):
        if statement.lstrip().upper().startswith("SELECT"):
            self.seen.append((statement, parameters))

    def _raw(self, statement: str) -> None:  # sqlite3 gives it with the values expanded
        if statement.lstrip().upper().startswith("SELECT"):
            self.seen.append((statement, ()))

    def plans(self) -> list[tuple[str, list[str]]]:
        event.remove(self.store.engine, "before_cursor_execute", self._log)
        if self.store.reads_locally:
            self.store._reads.trace(None)
        with self.store.engine.connect() as conn:
            return [
                (
                    sql,
                    [row[-1] for row in conn.exec_driver_sql(f"EXPLAIN QUERY PLAN {sql}", params)],
                )
                for sql, params in self.seen
            ]


def assert_flat(plan: list[str], sql: str) -> None:
    for step in plan:
        assert "TEMP B-TREE" not in step, (step, sql)
        assert not step.startswith("SCAN jobs") or "USING" in step, (step, sql)
        assert not step.startswith("SCAN laws") or "USING" in step, (step, sql)


LIST_CASES = [
    ({}, "ix_jobs_created_id"),
    ({"status": ["failed"]}, "ix_jobs_status_created_id"),
    ({"status": ["failed", "successful", "accepted"]}, "ix_jobs_status_created_id"),
    ({"process": ["simulate"]}, "ix_jobs_process_created_id"),
    ({"process": ["simulate", "fit-law"]}, "ix_jobs_process_created_id"),
    ({"status": ["failed"], "process": ["simulate"]}, "ix_jobs_process_status_created_id"),
    (
        {"status": ["failed", "successful"], "process": ["simulate", "sweep"]},
        "ix_jobs_process_status_created_id",
    ),
    ({"parent": True}, "ix_jobs_parent_created_id"),
    ({"parent": True, "status": ["successful", "failed"]}, "ix_jobs_parent_status_created_id"),
    ({"parent": True, "process": ["simulate"]}, "ix_jobs_parent_created_id"),
]


@pytest.mark.parametrize("filters, index", LIST_CASES)
@pytest.mark.parametrize("with_cursor", [False, True])
def test_every_job_list_reads_its_index_without_sorting(store, filled, filters, index, with_cursor):
    kwargs = {k: v for k, v in filters.items() if k != "parent"}
    if filters.get("parent"):
        kwargs["parent_id"] = filled[1]
    first = store.page(**kwargs, limit=5)
    assert len(first.jobs) == 5 and first.next is not None
    statements = Statements(store)
    page = store.page(**kwargs, limit=5, after=first.next if with_cursor else None)
    plans = statements.plans()
    lists = [(sql, plan) for sql, plan in plans if "ORDER BY" in sql]
    assert lists, plans
    for sql, plan in plans:
        assert_flat(plan, sql)
    for sql, plan in lists:
        assert any(index in step for step in plan), (index, plan, sql)
    assert len(page.jobs) == 5
    assert db.LIST_INDEXES[frozenset(filters)] in {index, "ix_jobs_process_created_id"}


def test_the_other_queries_of_the_queue_use_indexes(store, filled):
    statements = Statements(store)
    store.children(filled[1])
    store.counts()
    store.laws.list()
    job, _ = store.submit("simulate", {"seed": 1}, idempotency_key="plan-test")
    store.claim("w")
    store.requeue_expired()
    store.dismiss(job.id)
    for sql, plan in statements.plans():
        assert_flat(plan, sql)


def test_number_matched_equals_a_count_of_the_rows(store, filled):  # both read paths
    with store.engine.connect() as conn:

        def count(where: str, **params) -> int:
            return conn.execute(text(f"SELECT count(*) FROM jobs WHERE {where}"), params).scalar()

        assert store.page(limit=1).total == count("1")
        assert store.page(status="failed", limit=1).total == count("status = 'failed'")
        assert store.page(process=["fit-law", "sweep"], status=["successful"], limit=1).total == (
            count("process IN ('fit-law', 'sweep') AND status = 'successful'")
        )
        assert (
            store.page(parent_id=filled[1], limit=1).total
            == SWEEP_RUNS
            == count("parent_id = :p", p=filled[1])
        )
    assert store.page(status=[], limit=1).total == 0


def _all_pages(store, limit: int, between=None, **filters) -> list[str]:
    seen, after = [], None
    while True:
        page = store.page(**filters, limit=limit, after=after, count=False)
        seen += [j.id for j in page.jobs]
        if page.next is None:
            return seen
        after = page.next
        if between is not None:
            between()


@pytest.mark.parametrize("fast", [True, False], ids=["sqlite3 reads", "sqlalchemy reads"])
def test_keyset_pages_neither_repeat_nor_miss_while_jobs_are_inserted(tmp_path, fast):
    url = f"sqlite:///{tmp_path / 'pages.sqlite'}"
    db.migrate(url)
    store = JobStore(url, sqlite3_paths=fast)
    try:
        for i in range(40):
            store.submit("simulate" if i % 3 else "predict", {"seed": i})
        # jobs that share a creation time: the id breaks the tie
        same = dt.datetime(2026, 1, 1, tzinfo=dt.UTC)
        with db.writer(store.engine).begin() as conn:
            conn.execute(
                insert(db.Job.__table__),
                [
                    {
                        "id": f"tie-{k:02d}",
                        "process": "simulate",
                        "status": "successful",
                        "inputs": {},
                        "progress": 100.0,
                        "request_hash": "0" * 64,
                        "attempts": 1,
                        "max_attempts": 3,
                        "created": same,
                        "updated": same,
                    }
                    for k in range(7)
                ],
            )
        before, _ = store.list_jobs(limit=1000)
        before_ids = [j.id for j in before]
        inserted: list[str] = []

        def insert_two() -> None:  # between two page reads: newer jobs arrive
            for _ in range(2):
                inserted.append(store.submit("simulate", {"seed": len(inserted) + 100})[0].id)

        for limit in (1, 3, 7, 10):
            now = [j.id for j in store.list_jobs(limit=1000)[0]]
            seen = _all_pages(store, limit, insert_two)
            assert seen == now, limit  # the same jobs, once each, newest first
        assert len(inserted) > 0 and not set(inserted) & set(before_ids)
        ordered = [(j.created, j.id) for j in before]
        assert ordered == sorted(ordered, reverse=True)

        simulate = [j.id for j in before if j.process == "simulate"]
        assert _all_pages(store, 4, insert_two, process="simulate", status="successful") == [
            j.id for j in before if j.process == "simulate" and j.status == "successful"
        ]
        assert len(simulate) > 7

        # two threads inserting while a third pages through
        stop = threading.Event()

        def writer() -> None:
            while not stop.is_set():
                store.submit("predict", {"x": 1})

        threads = [threading.Thread(target=writer) for _ in range(2)]
        for t in threads:
            t.start()
        try:
            now = [j.id for j in store.list_jobs(limit=1000)[0]]
            seen = _all_pages(store, 5)
        finally:
            stop.set()
            for t in threads:
                t.join(10)
        assert len(seen) == len(set(seen))
        assert set(now) <= set(seen)  # everything present when paging began was seen
    finally:
        store.close()


def test_cursor_round_trips_and_garbage_is_refused():
    cursor = Cursor(dt.datetime(2026, 12, 14, 4, 0, 1, 5, tzinfo=dt.UTC), "abc-def")
    assert Cursor.decode(cursor.encode()) == cursor
    for bad in ("", "%%%", "bm90LWEtY3Vyc29y", Cursor(cursor.created, "x" * 40).encode()):
        with pytest.raises(ValueError):
            Cursor.decode(bad)


def test_api_next_links_carry_a_cursor(tmp_path):
    settings = Settings(data_dir=tmp_path / "data", workers=0)
    with TestClient(create_app(settings)) as client:
        store = client.app.state.store
        ids = [store.submit("simulate", {"seed": i})[0].id for i in range(7)]
        seen, href, hops = [], "/jobs?limit=3&processID=simulate", 0
        while href:
            page = client.get(href).json()
            assert page["numberMatched"] == 7
            seen += [j["jobID"] for j in page["jobs"]]
            href = next((ln["href"] for ln in page["links"] if ln["rel"] == "next"), None)
            assert href is None or ("cursor=" in href and "processID=simulate" in href)
            hops += 1
        assert seen == ids[::-1] and hops == 3
        r = client.get("/jobs?cursor=not-a-cursor")
        assert r.status_code == 422 and r.json()["errors"][0]["field"] == "query.cursor"


def test_parse_wrk_reads_the_summary():
    out = """Running 3s test @ http://127.0.0.1:1/jobs
  2 threads and 50 connections
  Latency Distribution
     50%   12.50ms
     75%   20.00ms
     90%   30.00ms
     99%    1.20s
  4521 requests in 3.00s, 1.10MB read
  Non-2xx or 3xx responses: 3
Requests/sec:   1506.70
"""
    figures = parse_wrk(out)
    assert figures == {
        "requests": 4521,
        "requests_per_s": 1506.7,
        "bytes_per_request": pytest.approx(1.10 * 1024**2 / 4521),
        "p50_ms": 12.5,
        "p99_ms": 1200.0,
        "errors": 3,
    }
    small = out.replace("1.10MB read", "812.00B read")
    assert parse_wrk(small)["bytes_per_request"] == pytest.approx(812 / 4521)
