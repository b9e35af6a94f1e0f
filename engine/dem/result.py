"""The output of one run: arrays sampled on a regular time grid.

Shapes use F = number of frames (t = 0 included) and N = number of particles.
All quantities are dimensionless (docs/model.md §1.1).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from floclab.engine.dem.scene import Scene

#: Force components recorded on the left particle (index 0) of a binary scene.
FORCE_COMPONENTS = ("drag", "gravity", "lubrication", "cohesion", "contact", "net")


@dataclass
class Result:
    """Sampled trajectory of one run.

    Attributes
    ----------
    scene : the Scene that was run.
    t : (F,) float64, sample times; t[0] = 0, spacing scene.steps_per_sample*dt.
    positions : (F, N, 2) float64, wrapped into [0, Lx) x [0, Ly).
    velocities : (F, N, 2) float64.
    omega : (F, N) float64, angular velocity about z.
    labels : (F, N) int32, floc label of each particle; labels are 0..n_f-1,
        numbered in order of each floc's lowest particle index.
    n_f : (F,) int32, number of flocs N_f(t).
    forces : for the binary scene, {component: (F, 2) float64} force on
        particle 0 (the left one) with the components FORCE_COMPONENTS; the
        normal lubrication is reported by its formula at the sampled state
        (the integrator applies it implicitly). None otherwise.
    gap : (F,) float64 surface gap zeta of a two-particle scene, else None.
    completed : False when the run was stopped early (should_stop); then the
        arrays hold the frames up to the stop.
    stats : counters of the run (steps, particle_steps, neighbor_rebuilds,
        max_overlap in units of D, wall_seconds).
    continuation : for a scene with ``settle``, the record of its
        continuation (floclab.engine.analysis.continuation: t_end, t_max, t_run, checks,
        settled, capped, ...); None for a run of fixed length.
    """

    scene: Scene
    t: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    omega: np.ndarray
    labels: np.ndarray
    n_f: np.ndarray
    forces: dict[str, np.ndarray] | None = None
    gap: np.ndarray | None = None
    completed: bool = True
    stats: dict = field(default_factory=dict)
    continuation: dict | None = None

    @property
    def n_frames(self) -> int:
        return int(self.t.shape[0])

    @property
    def n_particles(self) -> int:
        return int(self.positions.shape[1])

    def floc_sizes(self, frame: int) -> np.ndarray:
        """Particles per floc (N_p,local) at one frame, shape (n_f,)."""
        return np.bincount(self.labels[frame], minlength=int(self.n_f[frame]))
