"""The one atomic file writer: every file of results goes through it.

A file is written under a hidden temporary name in its own folder
(``.<name>.<hex>.tmp``), flushed and fsynced, renamed onto its final name
(``os.replace``, atomic on POSIX) and the folder fsynced, so that:

* a reader (the API serving a trajectory, a report drawing a figure) sees
  no file or the whole file, never a half-written one;
* after a crash or a power cut a file that exists is complete (the fsync
  of the file before the rename, and of the folder after it, which makes
  the rename itself durable);
* a write that fails (a full disk: ``OSError`` ENOSPC; a read-only or
  vanished folder) leaves no temporary behind and raises; the final name
  keeps what it held before, if anything.

The temporary's name is what :func:`floclab.service.store.files.reconcile`
recognises as the leftover of a writer that died (``.<job>.h5md.<hex>.tmp``).

Writers: :func:`floclab.engine.io.h5md.write_result` (trajectories),
:func:`floclab.service.store.files.write_atomic` (figures), the Dask
executor's received files, a backup's manifest (:func:`write_bytes`); the
command line's result files: ``floclab run --summary``, ``floclab export``
(through :func:`atomic_path`, since gsd writes by file name), the records
CSVs (:func:`floclab.engine.campaign.design.write_records_csv`), the width
table, ``floclab validate --json`` / ``--write-calibrations``
(:func:`write_text`).
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def temporary_name(path: Path) -> Path:
    """The hidden temporary beside ``path`` that a write goes through."""
    return path.with_name(f".{path.name}.{uuid.uuid4().hex[:12]}.tmp")


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path to write ``path``'s content to; on a clean exit it is fsynced
    and renamed onto ``path`` (and the folder fsynced); on an error it is removed.

    The folder must exist: it is not created here, so that a data folder that
    vanished is an error and not a new empty folder on another disk.
    """
    path = Path(path)
    tmp = temporary_name(path)
    try:
        yield tmp
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_folder(path.parent)


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` as the file ``path``, atomically and durably; returns the path."""
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as handle:
        handle.write(data)
    return path


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) as the file ``path``, atomically and durably; returns the path."""
    return write_bytes(path, text.encode("utf-8"))


def fsync_folder(folder: Path) -> None:
    """Make the entries of ``folder`` (a rename into it) durable."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # pragma: no cover - a system that cannot open folders
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover - some filesystems refuse fsync on a folder
        pass
    finally:
        os.close(fd)
