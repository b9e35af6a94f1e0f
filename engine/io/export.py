"""Export a trajectory to formats that OVITO and VMD open directly.

    floclab export RUN.h5md --format gsd            # -> RUN.gsd
    floclab export RUN.h5md --format lammps-dump    # -> RUN.lammpstrj

* **GSD** (HOOMD-blue's schema, written with the ``gsd`` package): one frame
  per output frame, ``configuration.dimensions = 2`` and a 2-D box
  (Lx, Ly, Lz = 0), particle type ``P`` (primary particle), its
  ``diameter`` D (so viewers draw the particles at their size), positions
  and velocities (z = 0). HOOMD boxes are centred on the origin, so the
  positions are shifted by -(Lx/2, Ly/2); ``log/floclab/origin`` holds that
  shift. Per-particle extras are GSD log quantities, which OVITO reads as
  particle properties: ``log/particles/floc_label`` and
  ``log/particles/omega``; per frame ``log/floclab/time`` and
  ``log/floclab/n_f``.
* **LAMMPS dump text** (``.lammpstrj``, no dependency): ``ITEM: ATOMS id
  type x y z vx vy vz radius floc omegaz``, box ``pp pp pp`` from 0 to Lx,
  Ly and a unit third edge; TIMESTEP is the integration step.

Units: all values are floclab's dimensionless ones (lengths in L, velocities
in U0, times in L/U0), as in the H5MD file; GSD and LAMMPS dumps carry no
units. Positions are stored in single precision in GSD (its schema's
type), so they agree with the H5MD file to ~1e-7 relative.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from floclab.engine.dem.result import Result
from floclab.engine.io.atomic import atomic_path

#: format name -> file extension
FORMATS = {"gsd": ".gsd", "lammps-dump": ".lammpstrj"}
PARTICLE_TYPE = "P"


def export(result: Result, path: str | Path, fmt: str) -> Path:
    """Write ``result`` at ``path`` in format ``fmt`` (a key of FORMATS); returns the path."""
    path = Path(path)
    writers = {"gsd": write_gsd, "lammps-dump": write_lammps_dump}
    if fmt not in writers:
        raise ValueError(f"unknown format {fmt!r}; known: {', '.join(FORMATS)}")
    with atomic_path(path) as tmp:  # a reader sees no file or the whole file
        writers[fmt](result, tmp)
    return path


def _steps(result: Result) -> np.ndarray:
    return np.arange(result.n_frames, dtype=np.int64) * result.scene.steps_per_sample


def write_gsd(result: Result, path: Path) -> None:
    """GSD file in HOOMD's schema (module docstring)."""
    try:
        import gsd.hoomd
    except ImportError as exc:  # pragma: no cover - gsd is a dependency
        raise RuntimeError("the gsd package is needed for --format gsd") from exc
    scene = result.scene
    n = result.n_particles
    origin = np.array([scene.Lx / 2.0, scene.Ly / 2.0])
    steps = _steps(result)
    with gsd.hoomd.open(str(path), mode="w") as traj:
        for frame in range(result.n_frames):
            snap = gsd.hoomd.Frame()
            snap.configuration.step = int(steps[frame])
            snap.configuration.dimensions = 2
            snap.configuration.box = [scene.Lx, scene.Ly, 0.0, 0.0, 0.0, 0.0]
            snap.particles.N = n
            snap.particles.types = [PARTICLE_TYPE]
            snap.particles.typeid = np.zeros(n, dtype=np.uint32)
            snap.particles.diameter = np.full(n, scene.D, dtype=np.float32)
            pos = np.zeros((n, 3), dtype=np.float32)
            pos[:, :2] = result.positions[frame] - origin
            snap.particles.position = pos
            vel = np.zeros((n, 3), dtype=np.float32)
            vel[:, :2] = result.velocities[frame]
            snap.particles.velocity = vel
            snap.log = {
                "particles/floc_label": np.asarray(result.labels[frame], dtype=np.int32),
                "particles/omega": np.asarray(result.omega[frame], dtype=np.float64),
                "floclab/time": np.array([result.t[frame]], dtype=np.float64),
                "floclab/n_f": np.array([result.n_f[frame]], dtype=np.int32),
                "floclab/origin": origin.astype(np.float64),
            }
            traj.append(snap)


def write_lammps_dump(result: Result, path: Path) -> None:
    """LAMMPS text dump (module docstring), one block per frame."""
    scene = result.scene
    n = result.n_particles
    ids = np.arange(1, n + 1)
    steps = _steps(result)
    radius = scene.D / 2.0
    with open(path, "w") as out:
        for frame in range(result.n_frames):
            out.write(f"ITEM: TIMESTEP\n{int(steps[frame])}\n")
            out.write(f"ITEM: NUMBER OF ATOMS\n{n}\n")
            out.write("ITEM: BOX BOUNDS pp pp pp\n")
            out.write(f"0 {scene.Lx!r}\n0 {scene.Ly!r}\n-0.5 0.5\n")
            out.write("ITEM: ATOMS id type x y z vx vy vz radius floc omegaz\n")
            pos, vel = result.positions[frame], result.velocities[frame]
            rows = np.column_stack(
                [
                    ids,
                    np.ones(n),
                    pos[:, 0],
                    pos[:, 1],
                    np.zeros(n),
                    vel[:, 0],
                    vel[:, 1],
                    np.zeros(n),
                    np.full(n, radius),
                    result.labels[frame],
                    result.omega[frame],
                ]
            )
            np.savetxt(
                out,
                rows,
                fmt=["%d", "%d"] + ["%.17g"] * 7 + ["%d", "%.17g"],
            )


def default_output(source: Path, fmt: str) -> Path:
    """RUN.h5md -> RUN.gsd (or .lammpstrj) beside it."""
    return source.with_suffix(FORMATS[fmt])
