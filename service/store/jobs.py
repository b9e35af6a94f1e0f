"""The durable job queue: job states in the database, atomic claims, leases.

Life of a job::

    submit ─> accepted ─claim─> running ─complete─> successful
                 ^                 │  └──fail────> failed
                 └─lease expired───┘  (attempts < max_attempts, else failed)
    dismiss: accepted|running ─> dismissed   (a running worker sees it at
                                              its next heartbeat and stops)

Every write is one short ``BEGIN IMMEDIATE`` transaction (see
:mod:`floclab.service.store.db`), which is what makes :meth:`JobStore.claim`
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

All methods return plain :class:`~floclab.service.store.records.JobRecord`
dataclasses (:mod:`.records`), never live ORM objects, so callers cannot
lazily hit a closed session. Jobs are read and inserted through one of two
paths chosen when the store is made (:mod:`.job_reads`, :mod:`.job_submits`:
plain sqlite3 on a SQLite file, else SQLAlchemy). The laws live beside the
jobs in :class:`~floclab.service.store.laws.LawStore` (``store.laws``).

Long module: the job's states and their transitions (submit, claim,
heartbeat, finish, release, requeue, dismiss) and a sweep's children deriving
its state are one design of short write transactions, read best in one place;
what is not a transition (records, read and insert paths) lives beside it.
"""

from __future__ import annotations

import datetime as dt
import heapq
import itertools
import logging
import threading
import uuid
from collections.abc import Callable, Iterable
from typing import Any, cast

from floclab.service.store import db
from floclab.service.store.calibrations import CalibrationStore
from floclab.service.store.db import (
    ACCEPTED,
    DISMISSED,
    FAILED,
    RUNNING,
    SUCCESSFUL,
    TERMINAL,
    Job,
    JobCount,
    utcnow,
)
from floclab.service.store.job_reads import Reads, SessionReads, SQLiteReads
from floclab.service.store.job_submits import CoreSubmits, SQLiteSubmits, Submits
from floclab.service.store.laws import LawStore, ensure_in
from floclab.service.store.records import (
    CHILD_KEY_PREFIX,
    RECORD_FIELDS,
    Cursor,
    IdempotencyConflict,
    JobNotFound,
    JobPage,
    JobRecord,
    ReservedIdempotencyKey,
    StoreBusy,
    Submission,
    child_key,
    record_of,
    request_hash,
)
from sqlalchemy import (
    ColumnElement,
    CursorResult,
    Engine,
    func,
    select,
    text,
    update,
)
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session

log = logging.getLogger(__name__)

#: a job list with more (status x process) combinations than this is read
#: with one IN query instead of one index range per combination
MAX_LIST_ARMS = 32


def _values(value: str | Iterable[str] | None) -> list[str] | None:
    if value is None:
        return None
    return list(dict.fromkeys([value] if isinstance(value, str) else value))


#: the fit-law jobs of a sweep (JobStore.fits_of)
_FITS_OF = text(
    "SELECT id FROM jobs WHERE process = 'fit-law' AND status = 'successful' AND EXISTS "
    "(SELECT 1 FROM json_each(jobs.inputs, '$.job_ids') AS run WHERE run.value = :sweep) "
    "ORDER BY created DESC, id LIMIT :n"
)
#: PRAGMA synchronous answers with a number
_SYNCHRONOUS_NAMES = {0: "OFF", 1: "NORMAL", 2: "FULL", 3: "EXTRA"}


def _ran_key(job: Job) -> str | None:
    """The content key of a job that has just succeeded: its scene and the version of
    the engine that ran it, which is this process's (a local worker completes its own
    jobs; a Dask worker refuses a job when its floclab is not the service's).

    Set at success rather than at submission because only successful jobs are ever
    looked up by key (``_reuse_finished``), and a job queued before an upgrade runs on
    the new engine: a key from its submission would name the old one, so a downgraded
    service would take the new engine's run for its own. It also keeps the key's
    hashing off the submission's path. A key that cannot be computed leaves the run
    successful, never reused (logged): the run is done, only its reuse is lost."""
    from floclab.service.store.reuse import key_of

    try:
        return key_of(job.process, job.inputs)
    except Exception:
        log.exception("job %s: no content key (it will not be reused)", job.id)
        return None


class JobStore:
    """Jobs in a SQL database (SQLite by default); ``laws``: the laws of the same database.

    ``engine_or_url``: an SQLAlchemy Engine from :func:`db.make_engine`, or a
    URL (an engine is made; the schema must exist: see :func:`db.migrate`).
    ``lease_seconds`` is the lease a heartbeat renews to; ``max_attempts``
    the default number of runs of a job before a lost worker fails it.
    ``sqlite3_paths``: on a SQLite file, read and insert jobs through plain
    sqlite3 (:mod:`.job_reads`, :mod:`.job_submits`); False: through SQLAlchemy,
    as on any other database (the tests run both).
    """

    def __init__(
        self,
        engine_or_url: Engine | str,
        *,
        lease_seconds: float = 30.0,
        max_attempts: int = 3,
        synchronous: str = db.DEFAULT_SYNCHRONOUS,
        busy_timeout_ms: int = db.BUSY_TIMEOUT_MS,
        sqlite3_paths: bool = True,
    ):
        if isinstance(engine_or_url, Engine):
            self.engine = engine_or_url
        else:
            self.engine = db.make_engine(
                str(engine_or_url), synchronous=synchronous, busy_timeout_ms=busy_timeout_ms
            )
        # The threads of one process queue for the write lock here, asleep,
        # rather than in SQLite's busy handler, which polls with sleeps of up
        # to 100 ms (SQLite's schedule), so those sleeps set the tail latency
        # of concurrent submissions (docs/service-internals.md, "Figures
        # behind the code's comments"); other processes still meet the busy
        # timeout.
        self._write_lock = threading.RLock()
        self._sessions = db.Sessions(self.engine, self._write_lock)
        self._writer = self._sessions.writer
        #: the laws, in the same database (:mod:`floclab.service.store.laws`)
        self.laws = LawStore(self.engine)
        #: the calibrations, in the same database (:mod:`floclab.service.store.calibrations`)
        self.calibrations = CalibrationStore(self.engine)
        url = make_url(str(self.engine.url))
        on_file = url.get_backend_name() == "sqlite" and url.database not in (None, "", ":memory:")
        direct = sqlite3_paths and on_file
        #: how jobs are read and inserted: plain sqlite3 on a SQLite file, else SQLAlchemy
        self._reads: Reads = (
            SQLiteReads(str(url.database), busy_timeout_ms)
            if direct
            else SessionReads(self._sessions)
        )
        self._submits: Submits = (
            SQLiteSubmits(str(url.database), self._synchronous_level(), busy_timeout_ms)
            if direct
            else CoreSubmits(self._writer)
        )
        self.lease_seconds = float(lease_seconds)
        self.max_attempts = int(max_attempts)
        self.busy_timeout_ms = int(busy_timeout_ms)

    @classmethod
    def from_settings(cls, settings, *, migrate: bool = False) -> JobStore:
        if migrate:
            db.migrate(settings.database_url)
        return cls(
            settings.database_url,
            lease_seconds=settings.lease_seconds,
            max_attempts=settings.max_attempts,
            synchronous=settings.sqlite_synchronous,
            busy_timeout_ms=int(settings.db_busy_seconds * 1000),
        )

    def _synchronous_level(self) -> str:
        """The engine's ``PRAGMA synchronous`` (``make_engine`` set it, or whoever made
        the engine given), for the store's own sqlite3 connections that write."""
        with self.engine.connect() as conn:
            level = conn.exec_driver_sql("PRAGMA synchronous").scalar()
        return _SYNCHRONOUS_NAMES.get(int(level or 0), db.DEFAULT_SYNCHRONOUS)

    @property
    def reads_locally(self) -> bool:
        """Lookups read a SQLite file on this machine (:class:`.job_reads.SQLiteReads`):
        microseconds, short enough for the API's event loop."""
        return isinstance(self._reads, SQLiteReads)

    def close(self) -> None:
        self._reads.close()
        self._submits.close()
        self.engine.dispose()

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
        submission = Submission(process, inputs, idempotency_key, parent_id, max_attempts)
        outcome = self.submit_many([submission])[0]
        if isinstance(outcome, Exception):
            raise outcome
        return outcome

    def submit_many(
        self, submissions: list[Submission]
    ) -> list[tuple[JobRecord, bool] | Exception]:
        """:meth:`submit` of each submission, committed together: one transaction and
        one fsync for all of them (what the API's write thread does with the
        submissions that arrived while it committed the previous ones).

        Returns, in order, each one's ``(record, created)`` or the exception
        :meth:`submit` would have raised for it. A job is durable when this
        returns. If the common transaction fails, each submission is tried
        again in a transaction of its own, so that one bad row fails only itself.
        """
        outcomes: list[tuple[JobRecord, bool] | Exception | None] = [None] * len(submissions)
        prepared: list[tuple[int, dict[str, Any], str | None]] = []
        for i, submission in enumerate(submissions):
            try:
                prepared.append((i, self._values(submission), submission.idempotency_key))
            except Exception as exc:  # e.g. a reserved key
                outcomes[i] = exc
        jobs = [(values, key) for _, values, key in prepared]
        # bounded like SQLite's own wait: a writer of this process stuck on another
        # process's lock (a backup) must not hold submissions longer than that
        if not self._write_lock.acquire(timeout=self.busy_timeout_ms / 1000):
            raise StoreBusy("the job store's writer waited too long for the database's lock")
        try:
            answers = self._insert_many(jobs)
        finally:
            self._write_lock.release()
        for (i, values, key), answer in zip(prepared, answers):
            if isinstance(answer, Exception):
                outcomes[i] = answer
                continue
            existing, existing_hash = answer
            if existing is None:
                outcomes[i] = (JobRecord(**{k: values[k] for k in RECORD_FIELDS}), True)
            elif existing_hash != values["request_hash"]:
                outcomes[i] = IdempotencyConflict(cast(str, key), existing.id)
            else:
                outcomes[i] = (existing, False)
        return cast(list[tuple[JobRecord, bool] | Exception], outcomes)

    def _insert_many(
        self, jobs: list[tuple[dict[str, Any], str | None]]
    ) -> list[tuple[JobRecord | None, str | None] | Exception]:
        """Each job inserted (or its key's job found), together if possible, under the
        write lock."""
        if not jobs:
            return []
        try:
            return list(self._submits.submit_many(jobs))
        except Exception as exc:
            if len(jobs) == 1:
                return [exc]
        answers: list[tuple[JobRecord | None, str | None] | Exception] = []
        for values, key in jobs:
            try:
                answers.append(self._submits.submit(values, key))
            except Exception as exc:
                answers.append(exc)
        return answers

    def _values(self, submission: Submission) -> dict[str, Any]:
        """The row of a new job for ``submission``."""
        key = submission.idempotency_key
        if key is not None and key.startswith(CHILD_KEY_PREFIX):
            raise ReservedIdempotencyKey(key)
        process, inputs = submission.process, submission.inputs
        now = utcnow()
        return {
            "id": str(uuid.uuid4()),
            "process": process,
            "status": ACCEPTED,
            "inputs": inputs,
            "outputs": None,
            "message": "queued",
            "progress": 0.0,
            "parent_id": submission.parent_id,
            "idempotency_key": key,
            "request_hash": request_hash(process, inputs, submission.parent_id),
            "attempts": 0,
            "max_attempts": submission.max_attempts or self.max_attempts,
            "worker_id": None,
            "lease_expires": None,
            "created": now,
            "started": None,
            "finished": None,
            "updated": now,
            # set when the run succeeds, by the engine that ran it (_finish)
            "content_key": None,
        }

    def _new_job(self, process, inputs, digest, key, parent_id, max_attempts) -> Job:
        from floclab.service.store.reuse import key_of

        now = utcnow()
        return Job(
            content_key=key_of(process, inputs),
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
    def get_nowait(self, job_id: str) -> JobRecord | None:
        """get() for the event loop (SQLite file reads only, see reads_locally):
        a WAL reader never waits for writers, but it can wait for a lock while
        the WAL is recovered; this lookup gives up after 50 ms with
        sqlite3.OperationalError ("database is locked") instead of stalling
        the loop for the busy timeout, and the caller waits in a thread."""
        if not self.reads_locally:
            raise RuntimeError("get_nowait needs local SQLite reads (reads_locally)")
        return self._reads.get(job_id, nowait=True)

    def get(self, job_id: str) -> JobRecord | None:
        """The job, or None when there is no such job."""
        return self._reads.get(job_id)

    def get_many(self, job_ids: Iterable[str]) -> dict[str, JobRecord]:
        """The jobs of ``job_ids`` that exist, by id (one query)."""
        ids = list(job_ids)
        if not ids:
            return {}
        return self._reads.get_many(ids)

    def list_jobs(
        self,
        status: str | Iterable[str] | None = None,
        process: str | Iterable[str] | None = None,
        parent_id: str | None = None,
        limit: int = 100,
        offset: int = 0,
    ) -> tuple[list[JobRecord], int]:
        """Jobs newest first, filtered; returns ``(page, total matching)``.

        See :meth:`page` for keyset pagination (what the API's links use).
        """
        page = self.page(status, process, parent_id, limit=limit, offset=offset)
        return page.jobs, int(page.total or 0)

    def page(
        self,
        status: str | Iterable[str] | None = None,
        process: str | Iterable[str] | None = None,
        parent_id: str | None = None,
        *,
        limit: int = 100,
        offset: int = 0,
        after: Cursor | None = None,
        count: bool = True,
    ) -> JobPage:
        """Jobs newest first (``created DESC, id DESC``), filtered, after a cursor.

        Each (status, process) combination asked for is one range of the
        index of its filter set (:data:`db.LIST_INDEXES`) read from ``after``
        for ``offset + limit + 1`` entries; the ranges are merged here. So a
        page costs the same with a million jobs stored as with ten
        (``offset`` still skips rows one by one: use ``after``). ``total``
        (when ``count``) comes from the ``job_counts`` table, or for a
        sweep's runs from the parent index (bounded by the sweep's size).
        """
        statuses, processes = _values(status), _values(process)
        if statuses == [] or processes == []:
            return JobPage([], 0 if count else None, None)
        by_index = processes if parent_id is None else None  # with a parent: a plain filter
        status_values: list[str | None] = [*statuses] if statuses else [None]
        process_values: list[str | None] = [*by_index] if by_index else [None]
        combos = list(itertools.product(status_values, process_values))
        want = offset + limit + 1
        arms: list[tuple[str | None, list[str] | None]]
        if len(combos) > MAX_LIST_ARMS:  # a pathological filter list: correct, not flat
            arms = [(None, processes if parent_id is None else None)]
        else:
            arms = [(st, [pr] if pr else None) for st, pr in combos]
        ranges, total = self._reads.page(arms, statuses, processes, parent_id, after, want, count)
        merged = heapq.merge(*ranges, key=lambda j: (j.created, j.id), reverse=True)
        rows = list(itertools.islice(merged, offset, want))
        more = len(rows) > limit
        rows = rows[:limit]
        cursor = Cursor(rows[-1].created, rows[-1].id) if more and rows else None
        return JobPage(rows, total, cursor)

    def children(self, parent_id: str) -> list[JobRecord]:
        """All children of a sweep parent, in submission order."""
        with self._sessions.read() as s:
            rows = s.scalars(
                select(Job).where(Job.parent_id == parent_id).order_by(Job.created, Job.id)
            ).all()
            return [record_of(j) for j in rows]

    def fits_of(self, sweep_id: str, limit: int) -> list[JobRecord]:
        """Successful fit-law jobs naming ``sweep_id`` among their ``job_ids``, newest
        first, at most ``limit``. On SQLite the (process, status, created, id) index
        gives the order and json_each the match, so the newest costs one row however
        many fits the store holds; elsewhere the newest thousand fits are filtered here."""
        if self.engine.dialect.name == "sqlite":
            with self.engine.connect() as conn:
                ids = [row[0] for row in conn.execute(_FITS_OF, {"sweep": sweep_id, "n": limit})]
            found = self.get_many(ids)
            return [found[i] for i in ids if i in found]
        jobs, _ = self.list_jobs(status=SUCCESSFUL, process="fit-law", limit=1000)
        return [j for j in jobs if sweep_id in (j.inputs.get("job_ids") or [])][:limit]

    def counts(self) -> dict[str, int]:
        """Number of jobs in each state (for /health)."""
        out = {status: 0 for status in db.STATUSES}
        with self._sessions.read() as s:
            if (
                self.engine.dialect.name == "sqlite"
            ):  # job_counts: kept by triggers: a few rows, not the whole table
                for status, n in s.execute(select(JobCount.status, JobCount.n)):
                    out[status] = out.get(status, 0) + int(n)
                return out
            rows = s.execute(select(Job.status, func.count()).group_by(Job.status)).all()
        out.update({status: int(n) for status, n in rows})
        return out

    # ------------------------------------------------------------ dismiss
    def dismiss(self, job_id: str) -> JobRecord:
        """Dismiss a job (OGC API - Processes: cancel it, or remove its results).

        An accepted or running job (and a sweep's open children) stops: a
        running job's worker sees the change at its next heartbeat. A
        finished job (successful or failed) loses its results: its outputs
        are cleared, and a finished sweep's runs are dismissed with it (the
        caller removes their files, see api/jobs.py). A dismissed job is
        returned unchanged. Raises :class:`JobNotFound`.
        """
        with self._sessions.write() as s:
            job = s.get(Job, job_id)
            if job is None:
                raise JobNotFound(job_id)
            if job.status == DISMISSED:
                return record_of(job)
            now = utcnow()
            finished = job.status in TERMINAL
            self._set_dismissed(job, now, finished)
            # an open sweep stops its open runs; a finished one takes its runs along
            kinds = [ACCEPTED, RUNNING, SUCCESSFUL, FAILED] if finished else [ACCEPTED, RUNNING]
            children = s.scalars(
                select(Job).where(Job.parent_id == job_id, Job.status.in_(kinds))
            ).all()
            for child in children:
                self._set_dismissed(child, now, child.status in TERMINAL)
            s.flush()
            if children:  # a sweep: its runs and counts now show the dismissed runs
                self._refresh_parent(s, job_id)
            if job.parent_id:
                self._refresh_parent(s, job.parent_id)
            return record_of(job)

    @staticmethod
    def _set_dismissed(job: Job, now: dt.datetime, finished: bool = False) -> None:
        job.status = DISMISSED
        job.message = "dismissed"
        if finished:  # its results go (OGC: a dismissal removes them)
            job.outputs = None
            job.message = "dismissed; its results were removed"
        else:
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
        with self._sessions.write() as s:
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
            return record_of(job)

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
        with self._sessions.write() as s:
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
        with self._sessions.write() as s:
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
                job.content_key = _ran_key(job)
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
        with self._sessions.write() as s:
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

    def retry_later(self, job_id: str, worker_id: str, reason: str) -> bool:
        """This attempt failed for a reason of the machine, not of the job (its outputs
        could not be written: a full disk): queue the job again, the attempt counted,
        or fail it when it has used all its attempts. False if no longer owned."""
        with self._sessions.write() as s:
            job = s.get(Job, job_id)
            if job is None or job.worker_id != worker_id or job.status != RUNNING:
                return False
            now = utcnow()
            if job.attempts >= job.max_attempts:
                job.status = FAILED
                job.message = f"failed after {job.attempts} attempts: {reason}"
                job.finished = now
            else:
                job.status = ACCEPTED
                job.progress = 0.0
                job.message = (
                    f"attempt {job.attempts} of {job.max_attempts} failed: {reason}; queued again"
                )
            job.worker_id = None
            job.lease_expires = None
            job.updated = now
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
        with self._sessions.write() as s:
            result = s.execute(
                update(Job)
                .where(Job.id == job_id, Job.worker_id == worker_id, Job.status == RUNNING)
                .values(lease_expires=past)
            )
            return cast(CursorResult[Any], result).rowcount == 1  # an UPDATE's result

    def requeue_expired(self, now: dt.datetime | None = None) -> list[JobRecord]:
        """Queue again the running jobs whose lease has passed (their worker died).

        A job that has used all its attempts is failed instead, with the
        reason. Returns the jobs changed.
        """
        now = now or utcnow()
        changed = []
        with self._sessions.write() as s:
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
            return [record_of(j) for j in changed]

    # ------------------------------------------------------------- sweeps
    def spawn_children(
        self,
        parent_id: str,
        worker_id: str,
        children: list[tuple[str, dict]],
        *,
        outputs: dict | None = None,
        reuse: Callable[[str, str], bool] | None = None,
    ) -> list[JobRecord]:
        """Insert a parent's child jobs and release the parent, in one transaction.

        The parent stays ``running`` without worker or lease; its progress
        and final status follow from its children. Children get the
        idempotency keys ``floclab-child:<parent_id>/<i>`` (:func:`child_key`,
        a prefix clients cannot use) and an existing child is only taken
        back if it is this parent's, so a parent run twice does not
        duplicate them and no client job is ever adopted as a child.
        ``outputs`` are kept on the parent (e.g. the expanded request).

        With ``reuse(source_id, child_id)`` (it gives the child the source's
        files and says whether it could), a new simulate child whose content
        key (:mod:`floclab.service.store.reuse`) is that of a successful job is
        inserted successful with that job's outputs, instead of queued.
        """
        with self._sessions.write() as s:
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
                    if reuse is not None and job.content_key is not None:
                        self._reuse_finished(s, job, reuse)
                    s.add(job)
                records.append(job)
            parent.worker_id = None
            parent.lease_expires = None
            parent.outputs = dict(outputs or {})
            if reuse is not None:
                parent.outputs["reused"] = sum(
                    1 for j in records if (j.outputs or {}).get("reused_from")
                )
            parent.updated = utcnow()
            s.flush()
            self._refresh_parent(s, parent_id)
            return [record_of(j) for j in records]

    @staticmethod
    def _reuse_finished(s: Session, job: Job, reuse: Callable[[str, str], bool]) -> None:
        """Make a new job successful with the outputs of a finished run of the same key."""
        from floclab.service.store.reuse import reused_outputs

        source = s.scalar(
            select(Job)
            # the partial index's condition, word for word (migration 0005)
            .where(Job.content_key == job.content_key, db.REUSABLE)
            .order_by(Job.finished, Job.id)
            .limit(1)
        )
        if source is None or not reuse(source.id, job.id):
            return
        now = utcnow()
        job.status = SUCCESSFUL
        job.outputs = reused_outputs(source.outputs or {}, source.id, job.id)
        job.message = f"reused the run of job {source.id} (same scene and engine)"
        job.progress = 100.0
        job.started = now
        job.finished = now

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

    # ================================================= executors' service-side helpers
    # Used by the worker pool's supervisor and by the Dask executor, which
    # both run in the service process: the only writer of the database.

    def mark_compiling(self, compiling: bool) -> int:
        """Show the queued jobs as waiting for the workers to compile the engine.

        ``True``: every accepted job not already marked gets the message
        :data:`COMPILING_MESSAGE` (status stays ``accepted``); ``False``: the
        marked ones read "queued" again. Returns the number of jobs changed.
        """
        marked: ColumnElement[bool] = Job.message.startswith(COMPILING_PREFIX)
        which: ColumnElement[bool]
        if compiling:
            which, message = Job.message.is_(None) | ~marked, COMPILING_MESSAGE
        else:
            which, message = marked, "queued"
        with self._sessions.write() as s:
            result = s.execute(
                update(Job)
                .where(Job.status == ACCEPTED, which)
                .values(message=message)
                .execution_options(synchronize_session=False)
            )
            return int(cast(CursorResult[Any], result).rowcount or 0)  # an UPDATE's result

    def release_running(self, worker_prefix: str, message: str) -> list[JobRecord]:
        """Give back to the queue every running job whose worker id starts with
        ``worker_prefix`` (the tasks of a previous service run, which can no
        longer report to anyone). The attempts are not counted."""
        with self._sessions.read() as s:
            rows = s.execute(
                select(Job.id, Job.worker_id).where(
                    Job.status == RUNNING, Job.worker_id.startswith(worker_prefix)
                )
            ).all()
        released = [
            job_id for job_id, worker_id in rows if self.release(job_id, str(worker_id), message)
        ]
        return [r for r in (self.get(job_id) for job_id in released) if r is not None]


#: Message prefix of a job that waits for (or is in) the engine's compilation.
COMPILING_PREFIX = "compiling: "
COMPILING_MESSAGE = (
    COMPILING_PREFIX + "queued; the workers are compiling the engine (the first start after "
    "an install takes about 10 s, later starts load numba's cache)"
)
