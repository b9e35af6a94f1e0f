"""The law store: flocculation laws in the ``laws`` table, beside the job store.

Laws are the paper's (inserted at the first start, id ``paper``) and those
that fit-law jobs store. A fit-law job's law is inserted in the transaction
that completes the job (:meth:`floclab.service.store.jobs.JobStore.complete`
calls :func:`ensure_in`), so a job dismissed or lost before it completes
stores none and a re-run stores it once.

floclab's own law (id ``floclab``) is shipped as package data
(engine/data/law_floclab.json, fitted from the campaign's records beside
it: see docs/analysis.md "floclab's law") and inserted at start by
:meth:`LawStore.ensure_shipped`, so a fresh install serves it next to the
paper's without running a campaign.

All methods return plain dicts ``{id, name, created (ISO 8601), body,
source_job_id}``, never live ORM objects.
"""

from __future__ import annotations

import uuid
from typing import Any

from floclab.engine.io import shipped
from floclab.service.store import db
from floclab.service.store.db import Law, utcnow
from sqlalchemy import Engine, select
from sqlalchemy.orm import Session

#: id of the paper's law in the store: the name ``predict`` knows it by
PAPER_LAW_ID = "paper"
#: laws shipped with floclab: id -> its file's name in floclab.engine.io.shipped
SHIPPED_LAWS = {"floclab": shipped.LAW}


def shipped_comparison() -> dict[str, Any]:
    """engine.law_comparison.compare_laws on the shipped campaign and one-at-a-time records."""
    return shipped.load_json(shipped.COMPARISON)


def shipped_law(law_id: str) -> dict[str, Any]:
    """A shipped law document: {id, name, provenance, law (the FittedLaw body)}."""
    return shipped.load_json(SHIPPED_LAWS[law_id])


def law_dict(law: Law) -> dict[str, Any]:
    """The JSON-safe dict of a law row."""
    return {
        "id": law.id,
        "name": law.name,
        "created": law.created.isoformat(),
        "body": law.body,
        "source_job_id": law.source_job_id,
    }


def ensure_in(
    session: Session, law_id: str, name: str, body: dict, source_job_id: str | None = None
) -> Law:
    """Insert the law with this id in ``session``'s transaction unless it exists."""
    law = session.get(Law, law_id)
    if law is None:
        law = Law(id=law_id, name=name, created=utcnow(), body=body, source_job_id=source_job_id)
        session.add(law)
        session.flush()
    return law


class LawStore:
    """Laws in the database of ``engine`` (the job store's: same file, same pool)."""

    def __init__(self, engine: Engine):
        self.engine = engine
        self._sessions = db.Sessions(engine)

    def add(
        self,
        name: str,
        body: dict,
        *,
        source_job_id: str | None = None,
        law_id: str | None = None,
    ) -> dict[str, Any]:
        """Store a law; ``law_id`` defaults to a new uuid. Returns it as a dict."""
        with self._sessions.write() as s:
            law = Law(
                id=law_id or str(uuid.uuid4()),
                name=name,
                created=utcnow(),
                body=body,
                source_job_id=source_job_id,
            )
            s.add(law)
            s.flush()
            return law_dict(law)

    def ensure(
        self, law_id: str, name: str, body: dict, *, source_job_id: str | None = None
    ) -> dict[str, Any]:
        """Insert the law with this id unless it exists (e.g. the paper's law at start)."""
        with self._sessions.write() as s:
            return law_dict(ensure_in(s, law_id, name, body, source_job_id))

    def ensure_paper(self) -> None:
        """The paper's law is always in /laws (inserted at the first start)."""
        from floclab.engine.laws import paper_law

        law = paper_law().model_dump(mode="json")
        self.ensure(PAPER_LAW_ID, "Zhao et al. (2020), eqs. 3.2-3.5", law)

    def ensure_shipped(self) -> list[str]:
        """Insert the shipped laws that are missing, and replace a stored shipped law
        whose body is not the one this release ships (a database from an older release
        keeps serving the law of its own release otherwise); returns the ids written."""
        added = []
        for law_id in SHIPPED_LAWS:
            doc = shipped_law(law_id)
            stored = self.get(law_id)
            if stored is None:
                self.ensure(law_id, doc["name"], doc["law"])
                added.append(law_id)
            elif stored["body"] != doc["law"] and stored["source_job_id"] is None:
                with self._sessions.write() as s:
                    law = s.get(Law, law_id)
                    if law is not None:
                        law.body = doc["law"]
                        law.name = doc["name"]
                added.append(law_id)
        return added

    def list(self) -> list[dict[str, Any]]:
        """All laws, oldest first."""
        with self._sessions.read() as s:
            return [law_dict(law) for law in s.scalars(select(Law).order_by(Law.created, Law.id))]

    def exists(self, law_id: str) -> bool:
        """Whether a law of this id is stored, without reading its body (floclab's
        carries its surrogate's design: decoding it was most of a predict's CPU
        with ``"law": "floclab"``, for a reference check)."""
        with self._sessions.read() as s:
            return s.scalar(select(Law.id).where(Law.id == law_id)) is not None

    def get(self, law_id: str) -> dict[str, Any] | None:
        """The law, or None when there is no such law."""
        with self._sessions.read() as s:
            law = s.get(Law, law_id)
            return law_dict(law) if law is not None else None
