"""simulate(scene) -> Result: one deterministic run of the cellular-flow model.

The numba kernel (integrate.advance) runs whole chunks of steps; between
chunks this module samples the output grid, reports progress, polls
should_stop and checks for non-finite numbers. A chunk is one output
interval, split further so that a chunk is at most ~4 million
particle-steps (a fraction of a second), which bounds the latency of
progress and cancellation without costing anything in the hot loop.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np
from numba import njit

from . import integrate as ig
from .errors import SimulationError
from .flocs import bond_distance, label_from_pairs
from .flow import cellular_velocity_field
from .forces import (
    cohesion,
    hertz_normal,
    lubrication_normal,
    lubrication_tangential,
    tangential_spring,
)
from .neighbors import VerletList
from .placement import initial_positions
from .result import FORCE_COMPONENTS, Result
from .scene import Scene

ProgressFn = Callable[[float, float], None]
StopFn = Callable[[], bool]

#: upper bound of particle-steps per kernel call
CHUNK_PARTICLE_STEPS = 4_000_000


@njit(cache=True)
def force_components(
    i,
    x,
    u,
    w,
    uf,
    start,
    nbr,
    shift,
    spring,
    kn_pair,
    prm,
    do_contact,
    do_friction,
    do_lub,
    do_coh,
    out,
):
    """Every force on particle i at the current state, by component.

    out (6, 2) receives drag, gravity, lubrication (normal by its formula,
    although the integrator applies it implicitly, plus tangential), cohesion,
    contact (normal + tangential from the stored spring, not advanced) and the
    net force. Diagnostics only: called at output times, never in the loop.
    """
    D = prm[ig.P_D]
    R = 0.5 * D
    St = prm[ig.P_ST]
    m = prm[ig.P_MASS]
    out[:, :] = 0.0
    out[0, 0] = -(m / St) * (u[i, 0] - uf[i, 0])
    out[0, 1] = -(m / St) * (u[i, 1] - uf[i, 1])
    out[1, 1] = -m * prm[ig.P_W] / St
    n = x.shape[0]
    for a in range(n):
        for k in range(start[a], start[a + 1]):
            b = nbr[k]
            if a != i and b != i:
                continue
            dx = x[b, 0] - x[a, 0] + shift[k, 0]
            dy = x[b, 1] - x[a, 1] + shift[k, 1]
            d = math.sqrt(dx * dx + dy * dy)
            nx = dx / d
            ny = dy / d
            zeta = d - D
            gx = u[a, 0] - u[b, 0]
            gy = u[a, 1] - u[b, 1]
            gn = gx * nx + gy * ny
            gt = gy * nx - gx * ny
            wt = R * (w[a] + w[b])
            sign = 1.0 if a == i else -1.0  # components computed as force on a
            if zeta <= prm[ig.P_ZETA_MIN]:
                if do_contact and kn_pair[k] > 0.0:
                    fnc = hertz_normal(prm[ig.P_ZETA_MIN] - zeta, gn, kn_pair[k], prm[ig.P_DN])
                    ft = 0.0
                    if do_friction:
                        # the stored spring, not advanced: a diagnostic only
                        ft, _ = tangential_spring(
                            spring[k],
                            gt + wt,
                            prm[ig.P_KT],
                            prm[ig.P_DT_DAMP],
                            prm[ig.P_FRICTION] * abs(fnc),
                        )
                    out[4, 0] += sign * (-fnc * nx - ft * ny)
                    out[4, 1] += sign * (-fnc * ny + ft * nx)
                if do_coh:
                    fc = cohesion(prm[ig.P_ZETA_MIN], prm[ig.P_LAM], prm[ig.P_CO])
                    out[3, 0] += sign * fc * nx
                    out[3, 1] += sign * fc * ny
            else:
                if do_lub and zeta <= prm[ig.P_LUB]:
                    fn = lubrication_normal(zeta, gn, m, D, St)
                    ft = lubrication_tangential(zeta, gt, wt, 0.5 * m / St, D, prm[ig.P_K2_SLOPE])
                    out[2, 0] += sign * (fn * nx - ft * ny)
                    out[2, 1] += sign * (fn * ny + ft * nx)
                if do_coh and zeta <= prm[ig.P_LAM]:
                    fc = cohesion(zeta, prm[ig.P_LAM], prm[ig.P_CO])
                    out[3, 0] += sign * fc * nx
                    out[3, 1] += sign * fc * ny
    for c in range(5):
        out[5, 0] += out[c, 0]
        out[5, 1] += out[c, 1]


class _State:
    """All arrays of a run, owned in one place and passed to the kernel."""

    def __init__(self, scene: Scene, initial: InitialState | None = None):
        n = scene.n_particles
        self.scene = scene
        if initial is None:
            self.x = initial_positions(scene)
            self.u = np.zeros((n, 2))
            self.w = np.zeros(n)
        else:
            self.x, self.u, self.w = initial.arrays(n)
        self.uf = np.zeros((n, 2))
        self.F = np.zeros((n, 2))
        self.T = np.zeros(n)
        self.sin_pi = np.zeros(2 * n)  # scratch of the flow evaluation
        self.cos_pi = np.zeros(2 * n)
        cap = scene.pair_capacity
        self.nl = VerletList(n, cap)
        self.nl.rebuild(self.x, scene.Lx, scene.Ly, scene.list_cutoff)
        self.x_ref = self.x.copy()
        self.lub_i = np.zeros(cap, np.int64)
        self.lub_j = np.zeros(cap, np.int64)
        self.lub_n = np.zeros((cap, 2))
        self.lub_fac = np.zeros(cap)
        self.prm = ig.parameter_array(scene)
        self.flags = (
            scene.contact,
            scene.contact and scene.friction,
            scene.lubrication,
            scene.uses_cohesion,
        )
        self.info = np.zeros(ig.N_INFO, np.int64)
        self.info[ig.I_N_PAIRS] = self.nl.n_pairs
        self.stats = np.zeros(1)
        cellular_velocity_field(self.x, self.uf)
        n_lub = ig.pair_forces(
            self.x,
            self.u,
            self.w,
            self.F,
            self.T,
            *self._lists(),
            self.prm,
            *self.flags,
            self.info,
            self.stats,
        )
        self.info[ig.I_N_LUB] = max(n_lub, 0)
        if n_lub < 0:
            raise SimulationError(
                "initial overlap beyond the bound",
                t=0.0,
                step=0,
                particles=(self.info[ig.I_P1], self.info[ig.I_P2]),
            )

    def _lists(self):
        nl = self.nl
        return (
            nl.start,
            nl.nbr,
            nl.shift,
            nl.spring,
            nl.kn,
            self.lub_i,
            self.lub_j,
            self.lub_n,
            self.lub_fac,
        )

    def advance(self, n_steps: int) -> int:
        ig.advance(
            n_steps,
            self.x,
            self.u,
            self.w,
            self.uf,
            self.F,
            self.T,
            self.x_ref,
            self.sin_pi,
            self.cos_pi,
            *self._lists(),
            self.prm,
            *self.flags,
            self.info,
            self.stats,
        )
        return int(self.info[ig.I_STEPS])

    def labels(self) -> tuple[np.ndarray, int]:
        labels = np.empty(len(self.x), np.int64)
        nl = self.nl
        n_f = label_from_pairs(
            self.x, nl.start, nl.nbr, nl.shift, bond_distance(self.scene.D), labels
        )
        return labels, n_f

    def wrapped_positions(self) -> np.ndarray:
        L = np.array([self.scene.Lx, self.scene.Ly])
        return self.x - L * np.floor(self.x / L)

    def forces_on(self, i: int) -> np.ndarray:
        out = np.zeros((len(FORCE_COMPONENTS), 2))
        nl = self.nl
        force_components(
            i,
            self.x,
            self.u,
            self.w,
            self.uf,
            nl.start,
            nl.nbr,
            nl.shift,
            nl.spring,
            nl.kn,
            self.prm,
            *self.flags,
            out,
        )
        return out

    def gap(self) -> float:
        s = self.scene
        dx = self.x[1] - self.x[0]
        L = np.array([s.Lx, s.Ly])
        dx -= L * np.round(dx / L)
        return float(np.hypot(*dx) - s.D)

    def check_finite(self, t: float, step: int) -> None:
        bad = ~(np.isfinite(self.x).all(1) & np.isfinite(self.u).all(1) & np.isfinite(self.w))
        if bad.any():
            raise SimulationError(
                "non-finite position or velocity",
                t=t,
                step=step,
                particles=tuple(np.flatnonzero(bad)[:10]),
            )


class InitialState:
    """A given initial state instead of the scene's standard one.

    positions (N, 2), velocities (N, 2) and omega (N,) (both default to rest).
    For restarts and for tests that need a prescribed collision.
    """

    def __init__(self, positions, velocities=None, omega=None):
        self.positions = np.array(positions, dtype=float)
        self.velocities = None if velocities is None else np.array(velocities, dtype=float)
        self.omega = None if omega is None else np.array(omega, dtype=float)

    def arrays(self, n: int):
        x = self.positions.reshape(-1, 2).copy()
        u = np.zeros((n, 2)) if self.velocities is None else self.velocities.reshape(-1, 2).copy()
        w = np.zeros(n) if self.omega is None else self.omega.reshape(-1).copy()
        if not (x.shape == (n, 2) and u.shape == (n, 2) and w.shape == (n,)):
            raise ValueError(f"initial state must hold N={n} particles")
        if not (np.isfinite(x).all() and np.isfinite(u).all() and np.isfinite(w).all()):
            raise ValueError("initial state must be finite")
        return x, u, w


def simulate(
    scene: Scene,
    *,
    progress: ProgressFn | None = None,
    should_stop: StopFn | None = None,
    initial: InitialState | None = None,
) -> Result:
    """Run a scene and return its sampled trajectory.

    progress(fraction, t) is called after every chunk; should_stop() is polled
    after every chunk and, when true, ends the run early with
    ``result.completed = False``. Raises SimulationError on NaN/inf or an
    overlap above scene.max_overlap * D. Bitwise deterministic for a scene.
    """
    if not isinstance(scene, Scene):
        scene = Scene.model_validate(scene)
    wall0 = time.perf_counter()
    st = _State(scene, initial)
    n = scene.n_particles
    dt = scene.time_step
    per_sample = scene.steps_per_sample
    n_frames = scene.n_samples + 1
    chunk = max(1, min(per_sample, CHUNK_PARTICLE_STEPS // max(n, 1)))

    t = np.arange(n_frames) * (per_sample * dt)
    pos = np.empty((n_frames, n, 2))
    vel = np.empty((n_frames, n, 2))
    omg = np.empty((n_frames, n))
    lab = np.empty((n_frames, n), np.int32)
    n_f = np.empty(n_frames, np.int32)
    binary = scene.kind == "binary"
    forces = np.empty((n_frames, len(FORCE_COMPONENTS), 2)) if binary else None
    gap = np.empty(n_frames) if n == 2 else None

    def record(frame: int) -> None:
        pos[frame] = st.wrapped_positions()
        vel[frame] = st.u
        omg[frame] = st.w
        labels, count = st.labels()
        lab[frame] = labels
        n_f[frame] = count
        if forces is not None:
            forces[frame] = st.forces_on(0)
        if gap is not None:
            gap[frame] = st.gap()

    record(0)
    steps = 0
    frames = 1
    completed = True
    total = scene.n_steps
    for frame in range(1, n_frames):
        left = per_sample
        while left > 0:
            todo = min(chunk, left)
            done = st.advance(todo)
            steps += done
            status = int(st.info[ig.I_STATUS])
            if status != ig.STATUS_OK:
                _raise_status(st, status, steps * dt, steps)
            left -= done
            if progress is not None:
                progress(steps / total, steps * dt)
            if should_stop is not None and left > 0 and should_stop():
                completed = False
                break
        if not completed:
            break
        st.check_finite(steps * dt, steps)
        record(frame)
        frames += 1
        if should_stop is not None and frame < n_frames - 1 and should_stop():
            completed = False
            break

    wall = time.perf_counter() - wall0
    stats = {
        "steps": steps,
        "dt": dt,
        "neighbor_rebuilds": int(st.info[ig.I_REBUILDS]),
        "max_overlap": float(st.stats[0] / scene.D),
        "wall_seconds": wall,
        "particle_steps_per_second": n * steps / wall if wall > 0 else math.nan,
    }
    return Result(
        scene=scene,
        t=t[:frames],
        positions=pos[:frames],
        velocities=vel[:frames],
        omega=omg[:frames],
        labels=lab[:frames],
        n_f=n_f[:frames],
        forces=None
        if forces is None
        else {c: forces[:frames, k].copy() for k, c in enumerate(FORCE_COMPONENTS)},
        gap=None if gap is None else gap[:frames],
        completed=completed,
        stats=stats,
    )


def _raise_status(st: _State, status: int, t: float, step: int) -> None:
    p1, p2 = int(st.info[ig.I_P1]), int(st.info[ig.I_P2])
    if status == ig.STATUS_OVERLAP:
        raise SimulationError(
            f"overlap above the bound {st.scene.max_overlap} D (runaway contact; lower "
            "dt or T_c, or check the parameters)",
            t=t,
            step=step,
            particles=(p1, p2),
        )
    if status == ig.STATUS_NOT_FINITE:
        raise SimulationError("non-finite position or velocity", t=t, step=step, particles=(p1,))
    raise SimulationError(
        f"neighbour list needs {p1} pairs, above the proven bound {st.nl.nbr.shape[0]}",
        t=t,
        step=step,
    )


def warm_up() -> float:
    """Compile (or load from the on-disk cache) every kernel; returns seconds."""
    t0 = time.perf_counter()
    simulate(Scene(N=8, t_end=0.01, output_interval=0.005, D=0.1, Co=1e-3))
    simulate(Scene(kind="binary", t_end=0.01, output_interval=0.005))
    return time.perf_counter() - t0
