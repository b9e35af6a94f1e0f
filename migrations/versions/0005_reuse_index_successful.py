"""The reuse index holds only the successful jobs with a content key.

``ix_jobs_content_key_status`` (0003) had an entry for every job: a NULL
for each sweep, fit-law or predict job, and one for each queued run that
moved with every status change. Reuse only ever asks for the successful job
of a key, the earliest finished (``JobStore._reuse_finished``:
``content_key = ? AND status = 'successful' ORDER BY finished, id LIMIT 1``),
and the key is now set when a run succeeds, by the engine that ran it. The
partial index ``ix_jobs_content_key_successful (content_key, finished, id)
WHERE status = 'successful' AND content_key IS NOT NULL`` serves that query
in its order, and a submission or a status change of a queued job writes
nothing into it. The store's query states the index's condition as it is
written here (``db.REUSABLE``), so SQLite's planner takes the index.

Downgrading to 0004 brings the former index back and keeps every row; but
the code of 0004 keys a run at submission, so a run submitted on its own
under 0005 and still queued (no key yet) keeps none when it succeeds there,
and is never reused. The key cannot be rebuilt in SQL (it hashes the
resolved scene); the run's results are not affected.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-21
"""

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None

SUCCESSFUL_WITH_KEY = "status = 'successful' AND content_key IS NOT NULL"


def upgrade() -> None:
    op.drop_index("ix_jobs_content_key_status", table_name="jobs")
    op.create_index(
        "ix_jobs_content_key_successful",
        "jobs",
        ["content_key", "finished", "id"],
        sqlite_where=sa.text(SUCCESSFUL_WITH_KEY),
    )


def downgrade() -> None:
    op.drop_index("ix_jobs_content_key_successful", table_name="jobs")
    op.create_index("ix_jobs_content_key_status", "jobs", ["content_key", "status"])
