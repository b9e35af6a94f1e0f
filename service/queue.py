"""The durable job queue: job states in the database, atomic claims, leases.

Life of a job::

    submit ─> accepted ─claim─> running ─complete─> successful
                 ^                 │  └──fail────> failed
                 └─lease expired───┘  (attempts < max_attempts, else failed)
    dismiss: accepted|running ─> dismissed   (a running worker sees it at
                                              its next heartbeat and stops)

Every write is one short ``BEGIN IMMEDIATE`` transaction (see
:mod:`floclab.service.db`), which is what makes :meth:`JobStore.claim`
atomic: the SELECT of the oldest accepted job and the UPDATE that takes it
happen under SQLite's write lock, so two workers can never take the same
job. The lease is the claim's expiry; a worker renews it with
:meth:`JobStore.heartbeat`, and :meth:`JobStore.requeue_expired` puts the
job of a worker that stopped renewing back in the queue.

Sweep parents (``parent_id`` links) never hold a worker while they wait: the
worker running a sweep calls :meth:`JobStore.spawn_children`, which inserts
the child jobs and releases the parent in the same transaction. From then
on the parent's progress and status are derived from its children each time
one of them changes (:meth:`JobStore._refresh_parent`).

All methods return plain :class:`JobRecord` dataclasses, never live ORM
objects, so callers cannot lazily hit a closed session. The laws live beside
the jobs in :class:`~floclab.service.law_store.LawStore` (``store.laws``).
"""

from __future__ import annotations

import builtins
import dataclasses
import datetime as dt
import hashlib
import json
import uuid
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from typing import Any, cast

from sqlalchemy import CursorResult, Engine, func, select, update
from sqlalchemy.orm import Session

from . import db
from .db import ACCEPTED, DISMISSED, FAILED, RUNNING, SUCCESSFUL, TERMINAL, Job, utcnow
from .law_store import LawStore, ensure_in


class JobNotFound(KeyError):
    """No job with this id."""

    def __init__(self, job_id: str):
        super().__init__(job_id)
        self.job_id = job_id

    def __str__(self) -> str:
        return f"no job with id {self.job_id!r}"


class IdempotencyConflict(ValueError):
    """The idempotency key was already used for a different request."""

    def __init__(self, key: str, job_id: str):
        super().__init__(
            f"Idempotency-Key {key!r} was already used for a different request "
            f"(job {job_id}); use a new key for a new request"
        )
        self.key = key
        self.job_id = job_id


#: Idempotency keys of sweep children start with this; clients may not use it
#: (JobStore.submit raises ReservedIdempotencyKey, the API answers 422), so a
#: client's key can never be taken for a child's.
CHILD_KEY_PREFIX = "floclab-child:"


def child_key(parent_id: str, index: int) -> str:
    """The idempotency key of a sweep's ``index``-th child."""
    return f"{CHILD_KEY_PREFIX}{parent_id}/{index}"


class ReservedIdempotencyKey(ValueError):
    """A client's idempotency key in the namespace of the sweep children."""

    def __init__(self, key: str):
        super().__init__(
            f"Idempotency-Key {key!r}: keys starting with {CHILD_KEY_PREFIX!r} are reserved "
            "for the runs of sweeps; use another key"
        )
        self.key = key


@dataclasses.dataclass(frozen=True)
class JobRecord:
    """A snapshot of one job row. Times are UTC-aware; progress is 0-100."""

    id: str
    process: str
    status: str
    inputs: dict
    outputs: dict | None
    message: str | None
    progress: float
    parent_id: str | None
    idempotency_key: str | None
    attempts: int
    max_attempts: int
    worker_id: str | None
    lease_expires: dt.datetime | None
    created: dt.datetime
    started: dt.datetime | None
    finished: dt.datetime | None
    updated: dt.datetime

    @property
    def terminal(self) -> bool:
        return self.status in TERMINAL

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe dict (ISO 8601 times)."""
        out = dataclasses.asdict(self)
        for key, value in out.items():
            if isinstance(value, dt.datetime):
                out[key] = value.isoformat()
        return out


def _record(job: Job) -> JobRecord:
    return JobRecord(
        id=job.id,
        process=job.process,
        status=job.status,
        inputs=job.inputs,
        outputs=job.outputs,
        message=job.message,
        progress=float(job.progress or 0.0),
        parent_id=job.parent_id,
        idempotency_key=job.idempotency_key,
        attempts=job.attempts,
        max_attempts=job.max_attempts,
        worker_id=job.worker_id,
        lease_expires=job.lease_expires,
        created=job.created,
        started=job.started,
        finished=job.finished,
        updated=job.updated,
    )


def request_hash(process: str, inputs: dict, parent_id: str | None = None) -> str:
    """Stable hash of a request, to tell a retry from a different request."""
    blob = json.dumps([process, inputs, parent_id], sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()


class JobStore:
    """Jobs in a SQL database (SQLite by default); ``laws``: the laws of the same database.

    ``engine_or_url``: an SQLAlchemy Engine from :func:`db.make_engine`, or a
    URL (an engine is made; the schema must exist: see :func:`db.migrate`).
    ``lease_seconds`` is the lease a heartbeat renews to; ``max_attempts``
    the default number of runs of a job before a lost worker fails it.
    """

    def __init__(
        self,
        engine_or_url: Engine | str,
        *,
        lease_seconds: float = 30.0,
        max_attempts: int = 3,
    ):
        if isinstance(engine_or_url, Engine):
            self.engine = engine_or_url
        else:
            self.engine = db.make_engine(str(engine_or_url))
        self._writer = db.writer(self.engine)
        #: the laws, in the same database (:mod:`floclab.service.law_store`)
        self.laws = LawStore(self.engine)
        self.lease_seconds = float(lease_seconds)
        self.max_attempts = int(max_attempts)

    @classmethod
    def from_settings(cls, settings, *, migrate: bool = False) -> JobStore:
        if migrate:
            db.migrate(settings.database_url)
        return cls(
            settings.database_url,
            lease_seconds=settings.lease_seconds,
            max_attempts=settings.max_attempts,
        )

    def close(self) -> None:
        self.engine.dispose()

    # ------------------------------------------------------------ sessions
    @contextmanager
    def _write(self) -> Iterator[Session]:
        """A short BEGIN IMMEDIATE transaction, committed on success."""
        with Session(self._writer, expire_on_commit=False) as session, session.begin():
            yield session

    @contextmanager
    def _read(self) -> Iterator[Session]:
        with Session(self.engine, expire_on_commit=False) as session, session.begin():
            yield session

    # ------------------------------------------------------------- submit
    def submit(
        self,
        process: str,
        inputs: dict,
        *,
        idempotency_key: str | None = None,
        parent_id: str | None = None,
        max_attempts: int | None = None,
    ) -> tuple[JobRecord, bool]:
        """Queue a job; returns ``(record, created)``.

        With an ``idempotency_key``: the same key and the same request give
        back the first job (``created`` False); the same key with a different
        request raises :class:`IdempotencyConflict`. Keys starting with
        :data:`CHILD_KEY_PREFIX` belong to sweep children
        (:class:`ReservedIdempotencyKey`).
        """
        if idempotency_key is not None and idempotency_key.startswith(CHILD_KEY_PREFIX):
            raise ReservedIdempotencyKey(idempotency_key)
        digest = request_hash(process, inputs, parent_id)
        with self._write() as s:
            if idempotency_key is not None:
                existing = s.scalar(select(Job).where(Job.idempotency_key == idempotency_key))
                if existing is not None:
                    if existing.request_hash != digest:
                        raise IdempotencyConflict(idempotency_key, existing.id)
                    return _record(existing), False
            job = self._new_job(process, inputs, digest, idempotency_key, parent_id, max_attempts)
            s.add(job)
            s.flush()
            return _record(job), True

    def _new_job(self, process, inputs, digest, key, parent_id, max_attempts) -> Job:
        now = utcnow()
        return Job(
            id=str(uuid.uuid4()),
            process=process,
            status=ACCEPTED,
            inputs=inputs,
            outputs=None,
            message="queued",
            progress=0.0,
            parent_id=parent_id,
            idempotency_key=key,
            request_hash=digest,
            attempts=0,
            max_attempts=max_attempts or self.max_attempts,
            created=now,
            updated=now,
        )

    # -------------------------------------------------------------- reads
    def get(self, job_id: str) -> JobRecord | None:
        """The job, or None when there is no such job."""
        with self._read() as s:
            job = s.get(Job, job_id)
            return _record(job) if job is not None else None

    def list(
        self,
        status: str | Iterable[str] | None = None,
        process: str | Iterable[str] | None = None,
        parent_id: str | None = None,
        limit: int = 100,
        offset: int = 0,
    ) -> tuple[builtins.list[JobRecord], int]:
        """Jobs newest first, filtered; returns ``(page, total matching)``."""
        query = select(Job)
        for column, value in ((Job.status, status), (Job.process, process)):
            if value is None:
                continue
            values = [value] if isinstance(value, str) else list(value)
            query = query.where(column.in_(values))
        if parent_id is not None:
            query = query.where(Job.parent_id == parent_id)
        with self._read() as s:
            total = s.scalar(select(func.count()).select_from(query.subquery()))
            rows = s.scalars(
                query.order_by(Job.created.desc(), Job.id).limit(limit).offset(offset)
            ).all()
            return [_record(j) for j in rows], int(total or 0)

    def children(self, parent_id: str) -> builtins.list[JobRecord]:
        """All children of a sweep parent, in submission order."""
        with self._read() as s:
            rows = s.scalars(
                select(Job).where(Job.parent_id == parent_id).order_by(Job.created, Job.id)
            ).all()
            return [_record(j) for j in rows]

    def counts(self) -> dict[str, int]:
        """Number of jobs in each state (for /health)."""
        with self._read() as s:
            rows = s.execute(select(Job.status, func.count()).group_by(Job.status)).all()
        out = {status: 0 for status in db.STATUSES}
        out.update({status: int(n) for status, n in rows})
        return out

    # ------------------------------------------------------------ dismiss
    def dismiss(self, job_id: str) -> JobRecord:
        """Dismiss an accepted or running job (and a sweep's open children).

        A running job's worker sees the change at its next heartbeat and
        stops. A job already finished is returned unchanged. Raises
        :class:`JobNotFound`.
        """
        with self._write() as s:
            job = s.get(Job, job_id)
            if job is None:
                raise JobNotFound(job_id)
            if job.status in TERMINAL:
                return _record(job)
            now = utcnow()
            self._set_dismissed(job, now)
            children = s.scalars(
                select(Job).where(Job.parent_id == job_id, Job.status.in_([ACCEPTED, RUNNING]))
            ).all()
            for child in children:
                self._set_dismissed(child, now)
            s.flush()
            if children:  # a sweep: its runs and counts now show the dismissed runs
                self._refresh_parent(s, job_id)
            if job.parent_id:
                self._refresh_parent(s, job.parent_id)
            return _record(job)

    @staticmethod
    def _set_dismissed(job: Job, now: dt.datetime) -> None:
        job.status = DISMISSED
        job.message = "dismissed"
        job.finished = now
        job.updated = now
        job.lease_expires = None
        # worker_id is kept: the supervisor uses it to find a worker that
        # ignores the dismissal and must be killed.

    # ------------------------------------------------------ worker side
    def claim(self, worker_id: str, lease_seconds: float | None = None) -> JobRecord | None:
        """Take the oldest accepted job for ``worker_id``; None when the queue is empty.

        Atomic: runs under the write lock, so each job is claimed once.
        """
        lease = self.lease_seconds if lease_seconds is None else float(lease_seconds)
        with self._write() as s:
            job = s.scalar(
                select(Job).where(Job.status == ACCEPTED).order_by(Job.created, Job.id).limit(1)
            )
            if job is None:
                return None
            now = utcnow()
            job.status = RUNNING
            job.worker_id = worker_id
            job.lease_expires = now + dt.timedelta(seconds=lease)
            job.attempts += 1
            job.started = now
            job.updated = now
            job.message = f"running (attempt {job.attempts} of {job.max_attempts})"
            s.flush()
            if job.parent_id:
                self._refresh_parent(s, job.parent_id)
            return _record(job)

    def heartbeat(
        self,
        job_id: str,
        worker_id: str,
        progress: float | None = None,
        message: str | None = None,
        lease_seconds: float | None = None,
    ) -> bool:
        """Renew the lease and record progress (0-100).

        Returns False when the worker no longer owns a running job: it was
        dismissed, or its lease expired and the job went back to the queue.
        The worker must then stop.
        """
        lease = self.lease_seconds if lease_seconds is None else float(lease_seconds)
        now = utcnow()
        values: dict[str, Any] = {
            "lease_expires": now + dt.timedelta(seconds=lease),
            "updated": now,
        }
        if progress is not None:
            values["progress"] = max(0.0, min(100.0, float(progress)))
        if message is not None:
            values["message"] = message
        with self._write() as s:
            result = s.execute(
                update(Job)
                .where(Job.id == job_id, Job.worker_id == worker_id, Job.status == RUNNING)
                .values(**values)
            )
            owned = cast(CursorResult[Any], result).rowcount == 1  # an UPDATE's result
            if owned and progress is not None:
                parent_id = s.scalar(select(Job.parent_id).where(Job.id == job_id))
                if parent_id:
                    self._refresh_parent(s, parent_id)
            return owned

    def complete(
        self, job_id: str, worker_id: str, outputs: dict, *, laws: Iterable[dict] = ()
    ) -> bool:
        """Mark the job successful with its outputs; False if no longer owned.

        ``laws`` ({id, name, body, source_job_id}) are stored in the same
        transaction, only when the job is completed, and only if no law with
        that id exists yet (a fit-law job stores its law exactly once).
        """
        return self._finish(job_id, worker_id, SUCCESSFUL, outputs, "finished", laws)

    def fail(self, job_id: str, worker_id: str, message: str) -> bool:
        """Mark the job failed with a message a person can act on.

        Not retried: a process that raises fails the same way again. Retries
        are for lost workers (see :meth:`requeue_expired`).
        """
        return self._finish(job_id, worker_id, FAILED, None, message)

    def _finish(self, job_id, worker_id, status, outputs, message, laws=()) -> bool:
        with self._write() as s:
            job = s.get(Job, job_id)
            if job is None or job.worker_id != worker_id or job.status != RUNNING:
                return False
            now = utcnow()
            for law in laws:
                ensure_in(s, law["id"], law["name"], law["body"], law.get("source_job_id"))
            job.status = status
            job.outputs = outputs
            job.message = message
            if status == SUCCESSFUL:
                job.progress = 100.0
            job.finished = now
            job.updated = now
            job.lease_expires = None
            s.flush()
            if job.parent_id:
                self._refresh_parent(s, job.parent_id)
            return True

    def release(self, job_id: str, worker_id: str, message: str = "interrupted") -> bool:
        """Give a running job back to the queue (a worker shutting down cleanly).

        The attempt is not counted against the job.
        """
        with self._write() as s:
            job = s.get(Job, job_id)
            if job is None or job.worker_id != worker_id or job.status != RUNNING:
                return False
            job.status = ACCEPTED
            job.worker_id = None
            job.lease_expires = None
            job.attempts = max(0, job.attempts - 1)
            job.progress = 0.0
            job.message = f"queued again ({message})"
            job.updated = utcnow()
            s.flush()
            if job.parent_id:
                self._refresh_parent(s, job.parent_id)
            return True

    def expire_lease(self, job_id: str, worker_id: str) -> bool:
        """End a dead worker's lease now; the next :meth:`requeue_expired` takes it.

        The supervisor calls this when it sees a worker process die, so its
        job runs again without waiting for the lease (the attempt counts).
        """
        past = utcnow() - dt.timedelta(seconds=1)
        with self._write() as s:
            result = s.execute(
                update(Job)
                .where(Job.id == job_id, Job.worker_id == worker_id, Job.status == RUNNING)
                .values(lease_expires=past)
            )
            return cast(CursorResult[Any], result).rowcount == 1  # an UPDATE's result

    def requeue_expired(self, now: dt.datetime | None = None) -> builtins.list[JobRecord]:
        """Queue again the running jobs whose lease has passed (their worker died).

        A job that has used all its attempts is failed instead, with the
        reason. Returns the jobs changed.
        """
        now = now or utcnow()
        changed = []
        with self._write() as s:
            expired = s.scalars(
                select(Job).where(
                    Job.status == RUNNING,
                    Job.lease_expires.is_not(None),
                    Job.lease_expires < now,
                )
            ).all()
            for job in expired:
                lost = f"worker {job.worker_id} stopped renewing its lease"
                if job.attempts >= job.max_attempts:
                    job.status = FAILED
                    job.message = (
                        f"failed after {job.attempts} attempts: {lost} "
                        "(the worker process died or hung each time)"
                    )
                    job.finished = now
                else:
                    job.status = ACCEPTED
                    job.progress = 0.0
                    job.message = f"queued again after attempt {job.attempts}: {lost}"
                job.worker_id = None
                job.lease_expires = None
                job.updated = now
                changed.append(job)
            s.flush()
            for parent_id in {j.parent_id for j in changed if j.parent_id}:
                self._refresh_parent(s, parent_id)
            return [_record(j) for j in changed]

    # ------------------------------------------------------------- sweeps
    def spawn_children(
        self,
        parent_id: str,
        worker_id: str,
        children: builtins.list[tuple[str, dict]],
        *,
        outputs: dict | None = None,
    ) -> builtins.list[JobRecord]:
        """Insert a parent's child jobs and release the parent, in one transaction.

        The parent stays ``running`` without worker or lease; its progress
        and final status follow from its children. Children get the
        idempotency keys ``floclab-child:<parent_id>/<i>`` (:func:`child_key`,
        a prefix clients cannot use) and an existing child is only taken
        back if it is this parent's, so a parent run twice does not
        duplicate them and no client job is ever adopted as a child.
        ``outputs`` are kept on the parent (e.g. the expanded request).
        """
        with self._write() as s:
            parent = s.get(Job, parent_id)
            if parent is None:
                raise JobNotFound(parent_id)
            if parent.worker_id != worker_id or parent.status != RUNNING:
                return []
            records = []
            for i, (process, inputs) in enumerate(children):
                key = child_key(parent_id, i)
                job = s.scalar(
                    select(Job).where(Job.idempotency_key == key, Job.parent_id == parent_id)
                )
                if job is None:
                    digest = request_hash(process, inputs, parent_id)
                    job = self._new_job(
                        process, inputs, digest, key, parent_id, parent.max_attempts
                    )
                    s.add(job)
                records.append(job)
            parent.worker_id = None
            parent.lease_expires = None
            parent.outputs = dict(outputs or {})
            parent.updated = utcnow()
            s.flush()
            self._refresh_parent(s, parent_id)
            return [_record(j) for j in records]

    def _refresh_parent(self, s: Session, parent_id: str) -> None:
        """Derive a waiting parent's progress, status and outputs from its children.

        successful when every child is finished and at least one succeeded;
        failed when all children failed (or were dismissed); a dismissed
        parent stays dismissed, only its ``outputs.runs`` and ``counts``
        follow its children.
        """
        parent = s.get(Job, parent_id)
        if parent is None:
            return
        waiting = parent.status == RUNNING and parent.worker_id is None
        if not waiting and parent.status != DISMISSED:
            return
        # only the columns needed: a large sweep's children carry big outputs
        kids = s.execute(
            select(Job.id, Job.status, Job.progress, Job.message)
            .where(Job.parent_id == parent_id)
            .order_by(Job.created, Job.id)
        ).all()
        now = utcnow()
        n = len(kids)
        by_status = {status: 0 for status in db.STATUSES}
        for kid in kids:
            by_status[kid.status] += 1
        done = sum(by_status[st] for st in TERMINAL)
        parent.progress = (
            100.0
            if n == 0
            else sum(100.0 if k.status in TERMINAL else (k.progress or 0.0) for k in kids) / n
        )
        outputs = dict(parent.outputs or {})
        outputs["runs"] = [{"job_id": k.id, "status": k.status, "message": k.message} for k in kids]
        outputs["counts"] = {st: by_status[st] for st in db.STATUSES}
        parent.outputs = outputs
        parent.updated = now
        if not waiting:
            return
        summary = (
            f"{by_status[SUCCESSFUL]} of {n} runs successful, {by_status[FAILED]} failed, "
            f"{by_status[DISMISSED]} dismissed, {n - done} to go"
        )
        parent.message = summary
        if done == n:
            parent.status = SUCCESSFUL if (by_status[SUCCESSFUL] > 0 or n == 0) else FAILED
            parent.finished = now
            parent.progress = 100.0 if parent.status == SUCCESSFUL else parent.progress
