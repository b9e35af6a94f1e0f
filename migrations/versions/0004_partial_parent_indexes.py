"""The two parent indexes hold only the jobs that have a parent (sweep runs).

``ix_jobs_parent_created_id`` and ``ix_jobs_parent_status_created_id`` serve
the sweep queries and ``/jobs?parent=``, which always ask for one parent
(``parent_id = ?``, which implies ``parent_id IS NOT NULL``, so SQLite's
planner uses a partial index there, and for the ON DELETE CASCADE lookup of a
deleted sweep's runs). A job submitted on its own has no parent: with full
indexes each such insert also wrote an entry (a page, a WAL frame) into both
for a NULL no query reads. Measured on the development machine, an insert and
its commit (synchronous=FULL) went from 0.28 to 0.24 ms of CPU.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-21
"""

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None

PARENT_INDEXES = [
    ("ix_jobs_parent_created_id", ["parent_id", "created", "id"]),
    ("ix_jobs_parent_status_created_id", ["parent_id", "status", "created", "id"]),
]


def upgrade() -> None:
    for name, columns in PARENT_INDEXES:
        op.drop_index(name, table_name="jobs")
        op.create_index(name, "jobs", columns, sqlite_where=sa.text("parent_id IS NOT NULL"))


def downgrade() -> None:
    for name, columns in PARENT_INDEXES:
        op.drop_index(name, table_name="jobs")
        op.create_index(name, "jobs", columns)
