"""Where job files live in the data folder, and how they are written.

Layout of ``data_dir``::

    floclab.sqlite            job database (default URL)
    trajectories/<job>.h5     one H5MD 1.1 trajectory per simulate job
    plots/<job>/<name>.png    plots of a run, made on demand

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


def trajectory_path(data_dir: str | Path, job_id: str) -> Path:
    """Absolute path of the trajectory file of a job (it may not exist yet)."""
    _check_id(job_id)
    return Path(data_dir).resolve() / TRAJECTORIES / f"{job_id}.h5"


def trajectory_relpath(job_id: str) -> str:
    """The path stored in a job's outputs, relative to the data folder."""
    _check_id(job_id)
    return f"{TRAJECTORIES}/{job_id}.h5"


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

    return read_result(trajectory_path(data_dir, job_id))


def delete_job_files(data_dir: str | Path, job_id: str) -> None:
    """Remove a job's trajectory and plots (missing files are fine)."""
    trajectory_path(data_dir, job_id).unlink(missing_ok=True)
    shutil.rmtree(Path(data_dir).resolve() / PLOTS / job_id, ignore_errors=True)


def _check_id(job_id: str) -> None:
    # Job ids are uuids; refuse anything that could escape the data folder.
    if not job_id or "/" in job_id or "\\" in job_id or job_id.startswith("."):
        raise ValueError(f"invalid job id {job_id!r}")
