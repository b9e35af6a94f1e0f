"""Migrations: a database created at revision 0001, with jobs and laws in it, upgraded to head."""

from __future__ import annotations

import datetime as dt
import json

from alembic import command
from floclab.service.store import db
from floclab.service.store.jobs import JobStore
from sqlalchemy import text


def _job_row(i: int, process: str, status: str, parent: str | None = None) -> dict:
    created = dt.datetime(2026, 12, 1, 12, 0, 0) + dt.timedelta(seconds=i)
    return {
        "id": f"00000000-0000-0000-0000-{i:012d}",
        "process": process,
        "status": status,
        "inputs": json.dumps({"seed": i}),
        "outputs": None,
        "message": None,
        "progress": 0.0,
        "parent_id": parent,
        "idempotency_key": None,
        "request_hash": "0" * 64,
        "attempts": 0,
        "max_attempts": 3,
        "worker_id": None,
        "lease_expires": None,
        "created": created.isoformat(sep=" ", timespec="microseconds"),
        "started": None,
        "finished": None,
        "updated": created.isoformat(sep=" ", timespec="microseconds"),
    }


def _at_0001_with_rows(url: str) -> list[dict]:
    command.upgrade(db.alembic_config(url), "0001")
    rows = [_job_row(0, "sweep", "running")]
    rows += [
        _job_row(i, "simulate", "accepted" if i % 3 else "failed", rows[0]["id"])
        for i in (1, 2, 3, 4)
    ]
    rows += [_job_row(i, "simulate", "successful") for i in range(5, 12)]
    rows += [_job_row(12, "fit-law", "successful")]
    engine = db.make_engine(url)
    try:
        with engine.begin() as conn:
            columns = ", ".join(rows[0])
            values = ", ".join(f":{k}" for k in rows[0])
            conn.execute(text(f"INSERT INTO jobs ({columns}) VALUES ({values})"), rows)
            conn.execute(
                text(
                    "INSERT INTO laws (id, name, created, body, source_job_id) "
                    "VALUES ('fit-1', 'refit', '2026-12-01 13:00:00.000000', '{}', :job)"
                ),
                {"job": rows[-1]["id"]},
            )
            assert conn.execute(text("SELECT version_num FROM alembic_version")).scalar() == "0001"
    finally:
        engine.dispose()
    return rows


def _indexes(conn, table: str) -> set[str]:
    return {
        name
        for (name,) in conn.execute(
            text("SELECT name FROM sqlite_master WHERE type = 'index' AND tbl_name = :t"),
            {"t": table},
        )
        if not name.startswith("sqlite_autoindex")
    }


def test_upgrade_from_0001_keeps_rows_and_adds_indexes_and_counts(tmp_path):
    url = f"sqlite:///{tmp_path / 'old.sqlite'}"
    rows = _at_0001_with_rows(url)
    db.migrate(url)  # what the service does at start

    engine = db.make_engine(url)
    try:
        with engine.connect() as conn:
            assert conn.execute(text("SELECT version_num FROM alembic_version")).scalar() == "0005"
            # 0002: the job lists' indexes; 0003, 0005: the content key's (reuse of
            # finished runs), which holds the successful runs with a key only
            assert _indexes(conn, "jobs") == set(db.LIST_INDEXES.values()) | {
                "ix_jobs_content_key_successful"
            }
            sql = conn.execute(
                text("SELECT sql FROM sqlite_master WHERE name = 'ix_jobs_content_key_successful'")
            ).scalar()
            assert sql.endswith("WHERE status = 'successful' AND content_key IS NOT NULL"), sql
            # 0004: the parent indexes hold the runs of sweeps only
            for name in ("ix_jobs_parent_created_id", "ix_jobs_parent_status_created_id"):
                sql = conn.execute(
                    text("SELECT sql FROM sqlite_master WHERE name = :n"), {"n": name}
                ).scalar()
                assert sql.endswith("WHERE parent_id IS NOT NULL"), sql
            # and the planner takes it for a parent query (it could not for a
            # condition that does not imply the index's: then INDEXED BY fails)
            runs = conn.execute(
                text(
                    "SELECT count(*) FROM jobs INDEXED BY ix_jobs_parent_created_id "
                    "WHERE parent_id = :p"
                ),
                {"p": rows[0]["id"]},
            ).scalar()
            assert runs == sum(1 for r in rows if r["parent_id"] == rows[0]["id"]) > 0
            # old rows carry no content key (they are never reused); calibrations exist
            assert (
                conn.execute(
                    text("SELECT count(*) FROM jobs WHERE content_key IS NOT NULL")
                ).scalar()
                == 0
            )
            assert conn.execute(text("SELECT count(*) FROM calibrations")).scalar() == 0
            assert _indexes(conn, "laws") == {"ix_laws_created_id", "ix_laws_source_job_id"}
            counts = dict(
                ((p, s), n)
                for p, s, n in conn.execute(text("SELECT process, status, n FROM job_counts"))
            )
    finally:
        engine.dispose()
    assert counts == {
        ("sweep", "running"): 1,
        ("simulate", "accepted"): 3,
        ("simulate", "failed"): 1,
        ("simulate", "successful"): 7,
        ("fit-law", "successful"): 1,
    }

    store = JobStore(url)
    try:
        # the old rows read back through the new queries, newest first
        jobs, total = store.list_jobs(limit=100)
        assert total == len(rows) == 13
        assert [j.id for j in jobs] == [r["id"] for r in reversed(rows)]
        runs, n_runs = store.list_jobs(parent_id=rows[0]["id"], status="accepted")
        assert n_runs == 3 and {j.id for j in runs} == {rows[i]["id"] for i in (1, 2, 4)}
        assert store.laws.get("fit-1")["source_job_id"] == rows[-1]["id"]
        # the triggers keep the counts from now on: insert, status change
        job, _ = store.submit("simulate", {"seed": 99})
        assert store.list_jobs(status="accepted", process="simulate")[1] == 4
        claimed = store.claim("w1")
        assert claimed is not None and claimed.id == rows[1]["id"]  # oldest accepted first
        assert store.counts() == {
            "accepted": 3,
            "running": 2,
            "successful": 8,
            "failed": 1,
            "dismissed": 0,
        }
        store.dismiss(job.id)
        assert store.list_jobs(status="dismissed")[1] == 1
    finally:
        store.close()


def test_downgrade_to_0001_and_up_again(tmp_path):
    url = f"sqlite:///{tmp_path / 'round.sqlite'}"
    rows = _at_0001_with_rows(url)
    db.migrate(url)
    command.downgrade(db.alembic_config(url), "0004")
    engine = db.make_engine(url)
    try:
        with engine.connect() as conn:  # 0005 undone: the reuse index of 0003 back
            assert "ix_jobs_content_key_status" in _indexes(conn, "jobs")
            assert "ix_jobs_content_key_successful" not in _indexes(conn, "jobs")
    finally:
        engine.dispose()
    command.downgrade(db.alembic_config(url), "0003")
    engine = db.make_engine(url)
    try:
        with engine.connect() as conn:  # 0004 undone: the parent indexes full again
            for name in ("ix_jobs_parent_created_id", "ix_jobs_parent_status_created_id"):
                sql = conn.execute(
                    text("SELECT sql FROM sqlite_master WHERE name = :n"), {"n": name}
                ).scalar()
                assert " WHERE " not in sql, sql
    finally:
        engine.dispose()
    command.downgrade(db.alembic_config(url), "0001")
    engine = db.make_engine(url)
    try:
        with engine.connect() as conn:
            assert "ix_jobs_status_created" in _indexes(conn, "jobs")
            tables = {n for (n,) in conn.execute(text("SELECT name FROM sqlite_master"))}
            assert "job_counts" not in tables and "trg_jobs_count_insert" not in tables
            assert conn.execute(text("SELECT count(*) FROM jobs")).scalar() == len(rows)
    finally:
        engine.dispose()
    db.migrate(url)
    store = JobStore(url)
    try:
        assert store.counts()["successful"] == 8
    finally:
        store.close()


def test_the_migrated_schema_is_the_models(tmp_path):
    """alembic's head and the ORM models (what the store's queries are written
    against) describe the same tables, columns and indexes."""
    from alembic.autogenerate import compare_metadata
    from alembic.migration import MigrationContext

    url = f"sqlite:///{tmp_path / 'head.sqlite'}"
    db.migrate(url)
    engine = db.make_engine(url)
    try:
        with engine.connect() as conn:
            # tables, columns, indexes and their columns (compare_metadata does not
            # see an index's WHERE clause: the partial ones are compared below)
            assert compare_metadata(MigrationContext.configure(conn), db.Base.metadata) == []
            partial = {
                name: sql
                for name, sql in conn.execute(
                    text("SELECT name, sql FROM sqlite_master WHERE type = 'index'")
                )
                if sql and " WHERE " in sql
            }
    finally:
        engine.dispose()
    models = {
        index.name: str(index.dialect_options["sqlite"]["where"])
        for table in db.Base.metadata.tables.values()
        for index in table.indexes
        if index.dialect_options["sqlite"]["where"] is not None
    }
    expected = {
        "ix_jobs_parent_created_id",
        "ix_jobs_parent_status_created_id",
        "ix_jobs_content_key_successful",
    }
    assert set(partial) == set(models) == expected
    for name, where in models.items():
        assert partial[name].endswith(f"WHERE {where}")
