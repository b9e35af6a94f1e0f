"""The job store on a real SQLite file: submission, claims, leases, dismissal, sweeps, laws."""

from __future__ import annotations

import datetime as dt
import multiprocessing as mp
import sqlite3
import threading

import pytest
from floclab.service.store import db
from floclab.service.store.jobs import JobStore
from floclab.service.store.records import (
    IdempotencyConflict,
    JobNotFound,
    ReservedIdempotencyKey,
    Submission,
    child_key,
)
from sqlalchemy import inspect, text


@pytest.fixture()
def url(tmp_path):
    url = f"sqlite:///{tmp_path / 'jobs.sqlite'}"
    db.migrate(url)
    return url


@pytest.fixture()
def store(url):
    store = JobStore(url, lease_seconds=5, max_attempts=3)
    yield store
    store.close()


def later(seconds: float) -> dt.datetime:
    return db.utcnow() + dt.timedelta(seconds=seconds)


# ------------------------------------------------------------------ schema
def test_migrate_creates_schema_and_is_idempotent(url):
    db.migrate(url)  # second run: nothing to do
    engine = db.make_engine(url)
    try:
        tables = set(inspect(engine).get_table_names())
        assert {"jobs", "laws", "calibrations", "alembic_version"} <= tables
        from alembic.script import ScriptDirectory

        head = ScriptDirectory.from_config(db.alembic_config(url)).get_current_head()
        assert head is not None and head != "0001"
        with engine.connect() as conn:
            assert conn.execute(text("SELECT version_num FROM alembic_version")).scalar() == head
            assert conn.execute(text("PRAGMA journal_mode")).scalar() == "wal"
            assert conn.execute(text("PRAGMA busy_timeout")).scalar() == db.BUSY_TIMEOUT_MS
    finally:
        engine.dispose()


def test_writes_begin_immediate(store):
    seen = []
    from sqlalchemy import event

    @event.listens_for(store.engine, "before_cursor_execute")
    def log(conn, cursor, statement, *args):
        if statement.startswith("BEGIN"):
            seen.append(statement)

    # submissions go through the store's own sqlite3 connection (SQLiteSubmits)
    store._submits.connection().set_trace_callback(
        lambda sql: seen.append(sql) if sql.startswith("BEGIN") else None
    )
    store.submit("simulate", {"N": 3})
    store.claim("w1")  # a write through SQLAlchemy
    store.counts()  # a read through SQLAlchemy (lookups and lists use plain sqlite3 reads)
    assert seen == ["BEGIN IMMEDIATE", "BEGIN IMMEDIATE", "BEGIN DEFERRED"]


def _core_store(url):
    """The store without its sqlite3 paths (as on any other database)."""
    return JobStore(url, lease_seconds=5, max_attempts=3, sqlite3_paths=False)


def test_sqlite3_submissions_write_the_rows_sqlalchemy_writes(url, store):
    from sqlalchemy import text

    core = _core_store(url)
    try:
        scene = {"kind": "binary", "t_end": 0.05}  # a valid scene: a content key
        fast, _ = store.submit("simulate", scene, idempotency_key="k-fast")
        slow, _ = core.submit("simulate", scene, idempotency_key="k-slow")
        odd = {"nested": {"a": [1, 2.5, None]}, "s": "é", "e": 1e-300}
        odd_fast, _ = store.submit("predict", odd)
        odd_slow, _ = core.submit("predict", odd)
        parent, _ = store.submit("sweep", {"grid": {}})
        child, _ = store.submit("simulate", {"N": 3}, parent_id=parent.id, max_attempts=5)
    finally:
        core.close()
    with store.engine.connect() as conn:
        rows = {
            r.id: r._asdict()
            for r in conn.execute(
                text("SELECT * FROM jobs WHERE id IN (:a, :b)"), {"a": fast.id, "b": slow.id}
            )
        }
        stamps = conn.execute(
            text("SELECT created, updated FROM jobs WHERE id IN (:a, :b)"),
            {"a": fast.id, "b": slow.id},
        ).all()
    a, b = rows[fast.id], rows[slow.id]
    differ = {"id", "idempotency_key", "created", "updated"}
    assert {k: v for k, v in a.items() if k not in differ} == {
        k: v for k, v in b.items() if k not in differ
    }
    # the same JSON text; no content key until the run succeeds (JobStore._finish)
    assert a["content_key"] is None and a["inputs"] == b["inputs"]
    with store.engine.connect() as conn:
        texts = conn.execute(
            text("SELECT inputs, outputs, content_key FROM jobs WHERE id IN (:a, :b)"),
            {"a": odd_fast.id, "b": odd_slow.id},
        ).all()
    assert texts[0] == texts[1] and texts[0][1] == "null"
    assert all(len(s) == len(stamps[0][0]) for row in stamps for s in row)  # the same format
    # read back (sqlite3 and SQLAlchemy) as returned
    assert store.get(fast.id) == fast and store.get(child.id) == child
    assert child.parent_id == parent.id and child.max_attempts == 5
    assert store.counts()["accepted"] == 6  # the job_counts triggers ran


def test_sqlite3_submissions_keep_the_durability_level(tmp_path):
    for level in ("FULL", "NORMAL"):
        url = f"sqlite:///{tmp_path / level}.sqlite"
        db.migrate(url)
        store = JobStore(url, synchronous=level)
        try:
            conn = store._submits.connection()
            number = conn.execute("PRAGMA synchronous").fetchone()[0]
            assert {1: "NORMAL", 2: "FULL"}[number] == level
        finally:
            store.close()


def test_a_failed_sqlite3_submission_leaves_nothing_and_the_store_usable(store):
    with pytest.raises(sqlite3.IntegrityError):  # no such parent (foreign keys are on)
        store.submit("simulate", {"N": 3}, parent_id="no-such-job")
    assert not store._submits.connection().in_transaction
    job, created = store.submit("simulate", {"N": 3})
    assert created and store.list_jobs()[1] == 1


# -------------------------------------------------------------- submission
def test_submit_get_list(store):
    a, created = store.submit("simulate", {"N": 10})
    assert created and a.status == "accepted" and a.attempts == 0 and a.max_attempts == 3
    b, _ = store.submit("sweep", {"grid": {}})
    assert store.get(a.id) == a
    assert store.get("missing") is None
    jobs, total = store.list_jobs()
    assert total == 2 and [j.id for j in jobs] == [b.id, a.id]  # newest first
    jobs, total = store.list_jobs(process="simulate")
    assert total == 1 and jobs[0].id == a.id
    jobs, total = store.list_jobs(status=["accepted"], limit=1, offset=1)
    assert total == 2 and len(jobs) == 1
    assert a.to_dict()["created"].endswith("+00:00")


def test_idempotent_submission(store):
    first, created = store.submit("simulate", {"N": 10, "Co": 1e-3}, idempotency_key="k1")
    again, created_again = store.submit("simulate", {"Co": 1e-3, "N": 10}, idempotency_key="k1")
    assert created and not created_again and again.id == first.id
    with pytest.raises(IdempotencyConflict) as err:
        store.submit("simulate", {"N": 11}, idempotency_key="k1")
    assert first.id in str(err.value)
    assert store.list_jobs()[1] == 1


@pytest.mark.parametrize("through", ["sqlite3", "sqlalchemy"])
def test_submissions_committed_together_answer_each_as_submit_would(url, through):
    store = JobStore(url, lease_seconds=5, max_attempts=3) if through == "sqlite3" else None
    store = store or _core_store(url)
    try:
        first, _ = store.submit("simulate", {"N": 1}, idempotency_key="k0")
        commits = []
        if store.reads_locally:  # and submits through sqlite3
            store._submits.connection().set_trace_callback(
                lambda sql: commits.append(sql) if sql == "COMMIT" else None
            )
        outcomes = store.submit_many(
            [
                Submission("simulate", {"N": 2}),
                Submission("simulate", {"N": 1}, idempotency_key="k0"),  # a replay
                Submission("simulate", {"N": 9}, idempotency_key="k0"),  # a conflict
                Submission("simulate", {"N": 3}, idempotency_key="k1"),
                Submission("simulate", {"N": 3}, idempotency_key="k1"),  # the one just above
                Submission("simulate", {"N": 4}, idempotency_key=child_key("p", 0)),
                Submission("sweep", {"grid": {}}, max_attempts=7),
            ]
        )
        new, replay, conflict, keyed, same, reserved, sweep = outcomes
        assert new[1] and store.get(new[0].id) == new[0]
        assert replay == (first, False)
        assert isinstance(conflict, IdempotencyConflict) and first.id in str(conflict)
        assert keyed[1] and same == (keyed[0], False)
        assert isinstance(reserved, ReservedIdempotencyKey)
        assert sweep[1] and sweep[0].max_attempts == 7
        assert store.list_jobs()[1] == 4  # the first job and three new ones
        if store.reads_locally:
            assert commits == ["COMMIT"]  # one transaction, one fsync
    finally:
        store.close()


def test_a_row_that_fails_in_a_batch_fails_only_itself(store, monkeypatch):
    insert = store._submits._insert

    def failing(conn, values, key):
        if values["inputs"] == {"bad": True}:
            raise sqlite3.IntegrityError("refused")
        return insert(conn, values, key)

    monkeypatch.setattr(store._submits, "_insert", failing)
    good, bad, other = store.submit_many(
        [Submission("simulate", {"N": 1}), Submission("x", {"bad": True}), Submission("y", {})]
    )
    assert isinstance(bad, sqlite3.IntegrityError)
    assert good[1] and other[1] and store.list_jobs()[1] == 2
    with pytest.raises(sqlite3.IntegrityError):
        store.submit("x", {"bad": True})


# ------------------------------------------------------------------ claims
def test_claim_takes_oldest_and_sets_lease(store):
    a, _ = store.submit("simulate", {"i": 0})
    b, _ = store.submit("simulate", {"i": 1})
    job = store.claim("w1", lease_seconds=10)
    assert job.id == a.id and job.status == "running" and job.worker_id == "w1"
    assert job.attempts == 1 and job.started is not None
    assert job.lease_expires > later(9)
    assert store.claim("w2").id == b.id
    assert store.claim("w3") is None


def _claim_all(url: str, worker: str, out) -> None:
    store = JobStore(url)
    while (job := store.claim(worker)) is not None:
        out.put((worker, job.id))
    out.put((worker, None))
    store.close()


def test_concurrent_claims_in_processes_take_each_job_once(store, url):
    ids = {store.submit("simulate", {"i": i})[0].id for i in range(60)}
    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    procs = [ctx.Process(target=_claim_all, args=(url, f"p{i}", out)) for i in range(3)]
    for p in procs:
        p.start()
    claimed, finished = [], 0
    while finished < len(procs):
        worker, job_id = out.get(timeout=60)
        if job_id is None:
            finished += 1
        else:
            claimed.append(job_id)
    for p in procs:
        p.join(timeout=10)
    assert sorted(claimed) == sorted(ids)  # every job once, none twice
    assert store.counts()["running"] == 60


def test_concurrent_claims_in_threads(store, url):
    ids = {store.submit("simulate", {"i": i})[0].id for i in range(40)}
    stores = [JobStore(url) for _ in range(4)]
    got: list[str] = []
    lock = threading.Lock()

    def work(s, name):
        while (job := s.claim(name)) is not None:
            with lock:
                got.append(job.id)

    threads = [threading.Thread(target=work, args=(s, f"t{i}")) for i, s in enumerate(stores)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert sorted(got) == sorted(ids)
    for s in stores:
        s.close()


# ------------------------------------------------------------------ leases
def test_heartbeat_renews_and_reports_progress(store):
    store.submit("simulate", {})
    job = store.claim("w1", lease_seconds=1)
    assert store.heartbeat(job.id, "w1", 42.0, "halfway", lease_seconds=30)
    now = store.get(job.id)
    assert now.progress == 42.0 and now.message == "halfway" and now.lease_expires > later(25)
    assert not store.heartbeat(job.id, "intruder", 50.0)


def test_complete_and_fail(store):
    store.submit("simulate", {"a": 1})
    store.submit("simulate", {"a": 2})
    one, two = store.claim("w"), store.claim("w")
    assert not store.complete(one.id, "other", {"x": 1})
    assert store.complete(one.id, "w", {"x": 1})
    assert not store.complete(one.id, "w", {"x": 2})  # already finished
    done = store.get(one.id)
    assert done.status == "successful" and done.outputs == {"x": 1} and done.progress == 100
    assert done.finished is not None and done.lease_expires is None
    assert store.fail(two.id, "w", "simulation failed: NaN at t=3")
    assert store.get(two.id).status == "failed"
    assert store.get(two.id).message == "simulation failed: NaN at t=3"


def test_expired_lease_requeues_then_runs_again(store):
    job, _ = store.submit("simulate", {})
    store.claim("dead", lease_seconds=1)
    assert store.requeue_expired() == []  # lease still valid
    changed = store.requeue_expired(now=later(2))
    assert [j.id for j in changed] == [job.id]
    again = store.get(job.id)
    assert again.status == "accepted" and again.worker_id is None and again.attempts == 1
    assert "dead" in again.message
    assert not store.heartbeat(job.id, "dead", 10)  # the dead worker lost it
    second = store.claim("alive")
    assert second.id == job.id and second.attempts == 2
    assert store.complete(job.id, "alive", {"ok": True})
    assert store.get(job.id).status == "successful"


def test_max_attempts_then_failed_with_reason(store):
    job, _ = store.submit("simulate", {}, max_attempts=2)
    for attempt in (1, 2):
        claimed = store.claim(f"w{attempt}", lease_seconds=1)
        assert claimed.attempts == attempt
        store.requeue_expired(now=later(2))
    final = store.get(job.id)
    assert final.status == "failed" and final.finished is not None
    assert "after 2 attempts" in final.message and "w2" in final.message
    assert store.claim("w3") is None


def test_expire_lease_and_release(store):
    a, _ = store.submit("simulate", {"a": 1})
    store.claim("w")
    assert store.expire_lease(a.id, "w")
    assert [j.id for j in store.requeue_expired()] == [a.id]
    again = store.claim("w2")
    assert store.release(again.id, "w2", "shutdown")
    back = store.get(a.id)
    assert back.status == "accepted" and back.attempts == 1  # release does not count


# ----------------------------------------------------------------- dismiss
def test_dismiss(store):
    queued, _ = store.submit("simulate", {"a": 1})
    running, _ = store.submit("simulate", {"a": 2})
    assert store.dismiss(queued.id).status == "dismissed"
    assert store.claim("w").id == running.id  # the dismissed one is skipped
    assert store.dismiss(running.id).status == "dismissed"
    assert not store.heartbeat(running.id, "w", 50)  # the worker must stop
    assert not store.complete(running.id, "w", {"late": True})
    assert store.get(running.id).outputs is None
    with pytest.raises(JobNotFound):
        store.dismiss("missing")


# ------------------------------------------------------------------ sweeps
def test_sweep_parent_follows_children(store):
    parent, _ = store.submit("sweep", {"grid": {"St": [0.1, 1]}})
    assert store.claim("w").id == parent.id
    kids = store.spawn_children(
        parent.id, "w", [("simulate", {"St": 0.1}), ("simulate", {"St": 1})]
    )
    assert [k.parent_id for k in kids] == [parent.id] * 2
    p = store.get(parent.id)
    assert p.status == "running" and p.worker_id is None and p.lease_expires is None
    assert len(p.outputs["runs"]) == 2 and p.progress == 0
    # running twice (first worker died after spawning) does not duplicate children
    assert store.spawn_children(parent.id, "w", [("simulate", {})]) == []
    first = store.claim("w1")
    store.heartbeat(first.id, "w1", 50)
    assert store.get(parent.id).progress == pytest.approx(25)
    store.complete(first.id, "w1", {"summary": {}})
    second = store.claim("w2")
    store.fail(second.id, "w2", "boom")
    p = store.get(parent.id)
    assert p.status == "successful" and p.finished is not None
    assert p.outputs["counts"]["successful"] == 1 and p.outputs["counts"]["failed"] == 1
    assert "1 of 2 runs successful" in p.message
    assert [c.id for c in store.children(parent.id)] == [k.id for k in kids]
    assert store.list_jobs(parent_id=parent.id)[1] == 2


def test_a_client_key_like_a_child_key_is_never_adopted_as_a_child(store):
    parent, _ = store.submit("sweep", {"grid": {"St": [0.1, 1]}})
    # a client's job whose key looks like the old "<parent>/<i>" child key
    client_job, _ = store.submit("simulate", {"St": 0.1}, idempotency_key=f"{parent.id}/0")
    assert store.claim("w").id == parent.id
    kids = store.spawn_children(
        parent.id, "w", [("simulate", {"St": 0.1}), ("simulate", {"St": 1})]
    )
    assert client_job.id not in [k.id for k in kids]
    assert [k.parent_id for k in kids] == [parent.id] * 2
    assert len(store.children(parent.id)) == 2
    assert store.get(client_job.id).parent_id is None
    assert [k.idempotency_key for k in kids] == [child_key(parent.id, 0), child_key(parent.id, 1)]
    # and the children's namespace is closed to clients
    with pytest.raises(ReservedIdempotencyKey):
        store.submit("simulate", {"St": 0.1}, idempotency_key=child_key(parent.id, 0))
    with pytest.raises(ReservedIdempotencyKey):
        store.submit("simulate", {"St": 0.1}, idempotency_key=child_key("other", 0))


def test_sweep_all_failed_and_dismissed_parent(store):
    parent, _ = store.submit("sweep", {})
    store.claim("w")
    store.spawn_children(parent.id, "w", [("simulate", {"i": 0}), ("simulate", {"i": 1})])
    kid = store.claim("w1")
    store.dismiss(parent.id)
    assert store.get(kid.id).status == "dismissed"
    assert all(c.status == "dismissed" for c in store.children(parent.id))
    assert store.get(parent.id).status == "dismissed"

    other, _ = store.submit("sweep", {"x": 1})
    store.claim("w")
    store.spawn_children(other.id, "w", [("simulate", {"j": 0})])
    k = store.claim("w1")
    store.fail(k.id, "w1", "bad")
    assert store.get(other.id).status == "failed"


def test_dismissed_and_released_runs_show_in_the_parent(store):
    parent, _ = store.submit("sweep", {})
    store.claim("w")
    store.spawn_children(parent.id, "w", [("simulate", {"i": i}) for i in range(3)])
    done, running = store.claim("w1"), store.claim("w2")
    store.complete(done.id, "w1", {"summary": {}})
    store.heartbeat(running.id, "w2", 60)
    p = store.get(parent.id)
    assert p.outputs["counts"]["running"] == 1 and p.progress == pytest.approx(160 / 3)
    # a worker shutting down gives its run back: the parent sees it queued again
    assert store.release(running.id, "w2", "shutdown")
    p = store.get(parent.id)
    assert p.outputs["counts"]["running"] == 0 and p.outputs["counts"]["accepted"] == 2
    assert [r["status"] for r in p.outputs["runs"]] == ["successful", "accepted", "accepted"]
    assert p.progress == pytest.approx(100 / 3) and "2 to go" in p.message
    # dismissing the sweep: its runs and counts show the dismissed runs
    store.claim("w3")
    store.dismiss(parent.id)
    p = store.get(parent.id)
    assert p.status == "dismissed"
    assert [r["status"] for r in p.outputs["runs"]] == ["successful", "dismissed", "dismissed"]
    assert p.outputs["counts"] == {
        "accepted": 0,
        "running": 0,
        "successful": 1,
        "failed": 0,
        "dismissed": 2,
    }


def test_empty_sweep_is_successful(store):
    parent, _ = store.submit("sweep", {})
    store.claim("w")
    store.spawn_children(parent.id, "w", [])
    assert store.get(parent.id).status == "successful"


# -------------------------------------------------------------------- laws
def test_laws(store):
    paper = store.laws.ensure("paper", "Zhao et al. 2020", {"a1": 1})
    assert store.laws.ensure("paper", "other", {"a1": 2})["body"] == {"a1": 1}
    job, _ = store.submit("fit-law", {})
    fitted = store.laws.add("refit", {"a1": 3}, source_job_id=job.id)
    assert [law["id"] for law in store.laws.list()] == [paper["id"], fitted["id"]]
    assert store.laws.get(fitted["id"])["source_job_id"] == job.id
    assert store.laws.get("nope") is None
    assert store.laws.exists("paper") and store.laws.exists(fitted["id"])
    assert not store.laws.exists("nope")
