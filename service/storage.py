"""Where job files live in the data folder, and how they are written.

Layout of ``data_dir``::

    floclab.sqlite            job database (default URL)
    trajectories/<job>.h5md   one H5MD 1.1 trajectory per simulate job
    plots/<job>/<name>.png    plots of a run, made on demand

Trajectories end in ``.h5md``, the extension from which MDAnalysis picks
its H5MD reader (``MDAnalysis.Universe(path)``). Data folders written by
older versions hold ``trajectories/<job>.h5``: those files stay readable
and downloadable (:func:`existing_trajectory_path` falls back to them), so
no migration is needed; renaming them to ``.h5md`` is harmless.

Trajectories are written by :func:`floclab.engine.h5md.write_result`, which
writes a temporary file in the same folder and renames it, so a file that
exists is always complete. Paths stored in job outputs are relative to
``data_dir``, so the folder can be moved (or mounted elsewhere in a
container) without rewriting the database.
"""

from __future__ import annotations

import shutil
from pathlib import Path

TRAJECTORIES = "trajectories"
PLOTS = "plots"
#: the extension of trajectories (engine.h5md.EXTENSION)
SUFFIX = ".h5md"
#: the extension older versions wrote; still read
LEGACY_SUFFIX = ".h5"


def trajectory_path(data_dir: str | Path, job_id: str) -> Path:
    """Absolute path of the trajectory file of a job (it may not exist yet)."""
    _check_id(job_id)
    return Path(data_dir).resolve() / TRAJECTORIES / f"{job_id}{SUFFIX}"


def existing_trajectory_path(data_dir: str | Path, job_id: str) -> Path:
    """The job's trajectory file: the ``.h5md`` one, else an older ``.h5`` one if present.

    Returns the ``.h5md`` path when neither exists (callers test ``is_file()``).
    """
    path = trajectory_path(data_dir, job_id)
    if not path.is_file():
        legacy = path.with_suffix(LEGACY_SUFFIX)
        if legacy.is_file():
            return legacy
    return path


def trajectory_relpath(job_id: str) -> str:
    """The path stored in a job's outputs, relative to the data folder."""
    _check_id(job_id)
    return f"{TRAJECTORIES}/{job_id}{SUFFIX}"


def plots_dir(data_dir: str | Path, job_id: str) -> Path:
    """Folder for the PNG plots of a job (created)."""
    _check_id(job_id)
    path = Path(data_dir).resolve() / PLOTS / job_id
    path.mkdir(parents=True, exist_ok=True)
    return path


def write_trajectory(result, data_dir: str | Path, job_id: str) -> Path:
    """Write a Result as the job's H5MD file, atomically; returns its path."""
    from floclab.engine.h5md import write_result

    path = trajectory_path(data_dir, job_id)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_result(result, path)
    return path


def read_trajectory(data_dir: str | Path, job_id: str):
    """The Result stored for a job (FileNotFoundError when there is none)."""
    from floclab.engine.h5md import read_result

    return read_result(existing_trajectory_path(data_dir, job_id))


def delete_job_files(data_dir: str | Path, job_id: str) -> None:
    """Remove a job's trajectory and plots (missing files are fine)."""
    path = trajectory_path(data_dir, job_id)
    path.unlink(missing_ok=True)
    path.with_suffix(LEGACY_SUFFIX).unlink(missing_ok=True)
    shutil.rmtree(Path(data_dir).resolve() / PLOTS / job_id, ignore_errors=True)


def _check_id(job_id: str) -> None:
    # Job ids are uuids; refuse anything that could escape the data folder.
    if not job_id or "/" in job_id or "\\" in job_id or job_id.startswith("."):
        raise ValueError(f"invalid job id {job_id!r}")
