"""Trajectories as H5MD 1.1 files: one file per run, written atomically.

Layout (H5MD 1.1, https://www.nongnu.org/h5md/h5md.html)::

    /h5md                       +version = [1, 1]
        /author                 +name
        /creator                +name = "floclab", +version
    /particles/trajectory
        /box                    +dimension = 3, +boundary = [periodic]*3
            /edges              step, time, value (F, 3) = [Lx, Ly, 1]
        /position               step (F,), time (F,), value (F, N, 3), z = 0
        /velocity               step, time, value (F, N, 3), v_z = 0
        /omega                  step, time, value (F, N)   angular velocity about z
        /floc_label             step, time, value (F, N)   int32 floc labels
    /observables
        /n_f                    step, time, value (F,)     number of flocs N_f(t)
        /floc_sizes             step, time, value (F, M)   particles per floc,
                                                           by label, padded with -1
        /forces/<component>     step, time, value (F, 2)   binary scene only
        /gap                    step, time, value (F,)     two-particle scenes only
    /parameters                 +scene_json, one attribute per scene field,
                                +completed, +stats_json, +derived_json

Choices and why:

* **3-D although the model is 2-D.** MDAnalysis (and most H5MD readers)
  only handle 3-D boxes and positions, so z is stored as 0 (positions and
  velocities) and the box has a dummy third edge of 1 (one vortex size L),
  marked periodic like the others (MDAnalysis supports fully periodic or
  fully open boxes only). :func:`read_result` drops z again.
* **The particle group is called "trajectory"**, the name MDAnalysis's own
  writer uses, so ``MDAnalysis.Universe(path, format="H5MD",
  convert_units=False)`` works without a topology file. All quantities are
  dimensionless (docs/model.md §1.1), so there are no H5MD unit attributes and
  MDAnalysis must be told ``convert_units=False``.
* **Box edges are time-dependent** (one row per frame, all equal) because
  MDAnalysis reads ``box/edges/value[frame]``. The ``step`` and ``time``
  datasets are written once and hard-linked into every element (H5MD
  allows shared step/time datasets).
* **Every observable is time-dependent** with one entry per frame: that is
  what MDAnalysis copies into ``ts.data``; anything else there would make
  its reader fail.
* **Atomic:** the file is written under a hidden temporary name in the same
  folder, flushed to disk (fsync) and ``os.replace``-d onto its final name,
  so a reader sees either no file or a complete one.
"""

from __future__ import annotations

import json
import os
import uuid
from pathlib import Path

import h5py
import numpy as np

from .result import Result
from .scene import Scene

H5MD_VERSION = (1, 1)
GROUP = "trajectory"
Z_EDGE = 1.0


def _floclab_version() -> str:
    try:
        from . import __version__

        return __version__
    except ImportError:  # pragma: no cover
        return "unknown"


def _element(group: h5py.Group, name: str, value: np.ndarray, step, time, **dataset_kw):
    """A time-dependent H5MD element: value plus hard links to the shared step/time."""
    element = group.create_group(name)
    element.create_dataset("value", data=value, **dataset_kw)
    element["step"] = step
    element["time"] = time
    return element


def _compressed(array: np.ndarray) -> dict:
    if array.ndim < 2 or array.size < 4096:
        return {}
    chunks = (1,) + array.shape[1:]
    return {"compression": "gzip", "compression_opts": 4, "shuffle": True, "chunks": chunks}


def _with_z(xy: np.ndarray) -> np.ndarray:
    frames, n, _ = xy.shape
    out = np.zeros((frames, n, 3), dtype=np.float64)
    out[:, :, :2] = xy
    return out


def _floc_sizes(labels: np.ndarray, n_f: np.ndarray) -> np.ndarray:
    width = max(1, int(n_f.max()) if n_f.size else 1)
    sizes = np.full((labels.shape[0], width), -1, dtype=np.int32)
    for frame in range(labels.shape[0]):
        counts = np.bincount(labels[frame], minlength=int(n_f[frame]))
        sizes[frame, : counts.size] = counts
    return sizes


def _attr(value):
    """A scene field as an HDF5 attribute (None has no HDF5 form: 'none')."""
    if value is None:
        return "none"
    return value


def write_result(result: Result, path: str | Path) -> Path:
    """Write ``result`` as an H5MD 1.1 file at ``path``, atomically. Returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    try:
        with h5py.File(tmp, "w") as f:
            _write(f, result)
        with open(tmp, "rb+") as handle:
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)
    return path


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # pragma: no cover - not all systems allow it
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def _write(f: h5py.File, result: Result) -> None:
    scene = result.scene
    frames = result.n_frames

    h5md = f.create_group("h5md")
    h5md.attrs["version"] = np.array(H5MD_VERSION, dtype=np.int32)
    h5md.create_group("author").attrs["name"] = "floclab user"
    creator = h5md.create_group("creator")
    creator.attrs["name"] = "floclab"
    creator.attrs["version"] = _floclab_version()

    traj = f.create_group(f"particles/{GROUP}")
    step = traj.create_dataset(
        "position/step", data=np.arange(frames, dtype=np.int64) * scene.steps_per_sample
    )
    time = traj.create_dataset("position/time", data=np.asarray(result.t, dtype=np.float64))
    position = _with_z(np.asarray(result.positions, dtype=np.float64))
    traj["position"].create_dataset("value", data=position, **_compressed(position))

    box = traj.create_group("box")
    box.attrs["dimension"] = np.int32(3)
    box.attrs["boundary"] = np.array([b"periodic"] * 3)
    edges = np.tile(np.array([scene.Lx, scene.Ly, Z_EDGE]), (frames, 1))
    _element(box, "edges", edges, step, time)

    velocity = _with_z(np.asarray(result.velocities, dtype=np.float64))
    _element(traj, "velocity", velocity, step, time, **_compressed(velocity))
    omega = np.asarray(result.omega, dtype=np.float64)
    _element(traj, "omega", omega, step, time, **_compressed(omega))
    labels = np.asarray(result.labels, dtype=np.int32)
    _element(traj, "floc_label", labels, step, time, **_compressed(labels))

    obs = f.create_group("observables")
    n_f = np.asarray(result.n_f, dtype=np.int32)
    _element(obs, "n_f", n_f, step, time)
    sizes = _floc_sizes(labels, n_f)
    _element(obs, "floc_sizes", sizes, step, time, **_compressed(sizes))
    obs["floc_sizes"].attrs["fill_value"] = -1
    if result.forces:
        forces = obs.create_group("forces")
        forces.attrs["particle"] = 0
        for name, value in result.forces.items():
            _element(forces, name, np.asarray(value, dtype=np.float64), step, time)
    if result.gap is not None:
        _element(obs, "gap", np.asarray(result.gap, dtype=np.float64), step, time)

    params = f.create_group("parameters")
    params.attrs["scene_json"] = scene.model_dump_json()
    for name, value in scene.model_dump().items():
        params.attrs[name] = _attr(value)
    params.attrs["completed"] = bool(result.completed)
    params.attrs["stats_json"] = json.dumps(result.stats, default=float)
    params.attrs["derived_json"] = json.dumps(scene.derived(), default=float)


def read_result(path: str | Path) -> Result:
    """Read a file written by :func:`write_result` back into a Result."""
    with h5py.File(path, "r") as f:
        params = f["parameters"]
        scene = Scene.model_validate_json(_text(params.attrs["scene_json"]))
        traj = f[f"particles/{GROUP}"]
        obs = f["observables"]
        forces = None
        if "forces" in obs:
            forces = {name: obs[f"forces/{name}/value"][()] for name in obs["forces"]}
        gap = obs["gap/value"][()] if "gap" in obs else None
        return Result(
            scene=scene,
            t=traj["position/time"][()],
            positions=traj["position/value"][:, :, :2],
            velocities=traj["velocity/value"][:, :, :2],
            omega=traj["omega/value"][()],
            labels=traj["floc_label/value"][()].astype(np.int32),
            n_f=obs["n_f/value"][()].astype(np.int32),
            forces=forces,
            gap=gap,
            completed=bool(params.attrs["completed"]),
            stats=json.loads(_text(params.attrs["stats_json"])),
        )


def _text(value) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)
