"""Indexes in the order of each job query, and job counts kept by triggers.

Every job list is ``ORDER BY created DESC, id DESC`` after equality filters
on status, process and/or parent; each filter set gets an index
``(filters..., created, id)`` so that a page is an index range read of
``limit`` rows, whatever the number of jobs stored (the old single-column
indexes made SQLite sort every matching row: ``USE TEMP B-TREE FOR ORDER
BY``). The claim query (oldest accepted first) uses the same
``(status, created, id)`` index forwards, the sweep queries
``(parent_id, created, id)``.

``job_counts`` holds the number of jobs per (process, status), maintained by
triggers in the same transaction as each insert, status change or delete,
so ``numberMatched`` and ``/health`` read a handful of rows instead of
counting the whole table. The upgrade fills it from the rows present.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-14
"""

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None

#: (name, columns) of the job indexes this revision creates
JOB_INDEXES = [
    ("ix_jobs_created_id", ["created", "id"]),
    ("ix_jobs_status_created_id", ["status", "created", "id"]),
    ("ix_jobs_process_created_id", ["process", "created", "id"]),
    ("ix_jobs_process_status_created_id", ["process", "status", "created", "id"]),
    ("ix_jobs_parent_created_id", ["parent_id", "created", "id"]),
    ("ix_jobs_parent_status_created_id", ["parent_id", "status", "created", "id"]),
]
OLD_JOB_INDEXES = [
    ("ix_jobs_process", ["process"]),
    ("ix_jobs_status", ["status"]),
    ("ix_jobs_parent_id", ["parent_id"]),
    ("ix_jobs_status_created", ["status", "created"]),
]

# SQLite triggers; the UPSERT needs SQLite >= 3.24 (2018).
TRIGGERS = {
    "trg_jobs_count_insert": """
        CREATE TRIGGER trg_jobs_count_insert AFTER INSERT ON jobs
        BEGIN
            INSERT INTO job_counts (process, status, n) VALUES (NEW.process, NEW.status, 1)
            ON CONFLICT (process, status) DO UPDATE SET n = n + 1;
        END""",
    "trg_jobs_count_delete": """
        CREATE TRIGGER trg_jobs_count_delete AFTER DELETE ON jobs
        BEGIN
            UPDATE job_counts SET n = n - 1
            WHERE process = OLD.process AND status = OLD.status;
        END""",
    "trg_jobs_count_update": """
        CREATE TRIGGER trg_jobs_count_update AFTER UPDATE OF status, process ON jobs
        WHEN OLD.status IS NOT NEW.status OR OLD.process IS NOT NEW.process
        BEGIN
            UPDATE job_counts SET n = n - 1
            WHERE process = OLD.process AND status = OLD.status;
            INSERT INTO job_counts (process, status, n) VALUES (NEW.process, NEW.status, 1)
            ON CONFLICT (process, status) DO UPDATE SET n = n + 1;
        END""",
}


def upgrade() -> None:
    for name, _ in OLD_JOB_INDEXES:
        op.drop_index(name, table_name="jobs")
    for name, columns in JOB_INDEXES:
        op.create_index(name, "jobs", columns)
    op.create_index("ix_laws_created_id", "laws", ["created", "id"])
    op.create_index("ix_laws_source_job_id", "laws", ["source_job_id"])
    op.create_table(
        "job_counts",
        sa.Column("process", sa.String(64), primary_key=True),
        sa.Column("status", sa.String(16), primary_key=True),
        sa.Column("n", sa.Integer(), nullable=False),
    )
    op.execute(
        "INSERT INTO job_counts (process, status, n) "
        "SELECT process, status, count(*) FROM jobs GROUP BY process, status"
    )
    if op.get_bind().dialect.name == "sqlite":
        for sql in TRIGGERS.values():
            op.execute(sql)


def downgrade() -> None:
    if op.get_bind().dialect.name == "sqlite":
        for name in TRIGGERS:
            op.execute(f"DROP TRIGGER IF EXISTS {name}")
    op.drop_table("job_counts")
    op.drop_index("ix_laws_source_job_id", table_name="laws")
    op.drop_index("ix_laws_created_id", table_name="laws")
    for name, _ in JOB_INDEXES:
        op.drop_index(name, table_name="jobs")
    for name, columns in OLD_JOB_INDEXES:
        op.create_index(name, "jobs", columns)
