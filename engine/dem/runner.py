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
from floclab.engine.dem import integrate as ig
from floclab.engine.dem.errors import SimulationError
from floclab.engine.dem.flocs import label_from_pairs
from floclab.engine.dem.forces import pair_interaction, pair_model
from floclab.engine.dem.neighbors import VerletList
from floclab.engine.dem.placement import initial_positions
from floclab.engine.dem.result import FORCE_COMPONENTS, Result
from floclab.engine.dem.scene import Scene
from numba import njit

ProgressFn = Callable[[float, float], None]
StopFn = Callable[[], bool]

#: upper bound of particle-steps per kernel call
CHUNK_PARTICLE_STEPS = 4_000_000


@njit(cache=True)
def force_components(i, state, lists, step, pair, out):
    """Every force on particle i at the current state, by component.

    out (6, 2) receives drag, gravity, lubrication (normal by its formula,
    although the integrator applies it implicitly, plus tangential), cohesion,
    contact (normal + tangential from the stored spring, not advanced) and the
    net force, from the same pair_interaction as the integrator. Diagnostics
    only: called at output times, never in the loop.
    """
    x = state.x
    u = state.u
    w = state.w
    uf = state.uf
    start = lists.start
    nbr = lists.nbr
    shift = lists.shift
    R = pair.R
    m = step.mass
    St = step.St
    out[:, :] = 0.0
    out[0, 0] = -(m / St) * (u[i, 0] - uf[i, 0])
    out[0, 1] = -(m / St) * (u[i, 1] - uf[i, 1])
    out[1, 1] = -m * step.W / St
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
            zeta = d - pair.D
            gx = u[a, 0] - u[b, 0]
            gy = u[a, 1] - u[b, 1]
            gn = gx * nx + gy * ny
            gt = gy * nx - gx * ny
            wt = R * (w[a] + w[b])
            sign = 1.0 if a == i else -1.0  # terms are the force on a
            p = pair_interaction(zeta, gn, gt, wt, lists.kn[k], lists.spring[k], pair, False)
            out[2, 0] += sign * (p.lubrication_n * nx - p.lubrication_t * ny)
            out[2, 1] += sign * (p.lubrication_n * ny + p.lubrication_t * nx)
            out[3, 0] += sign * p.cohesion_n * nx
            out[3, 1] += sign * p.cohesion_n * ny
            out[4, 0] += sign * (p.contact_n * nx - p.contact_t * ny)
            out[4, 1] += sign * (p.contact_n * ny + p.contact_t * nx)
    for c in range(5):
        out[5, 0] += out[c, 0]
        out[5, 1] += out[c, 1]


def _compiled(dispatcher, args: tuple) -> Callable | None:
    """The compiled specialization of a numba dispatcher for these arguments.

    Calling it skips numba's per-call typing of the arguments, which for the
    record arguments (NamedTuples of arrays and floats) costs as much as
    many steps of a small scene, at every chunk (measured: ``floclab bench
    calls``, docs/numerics.md, "The figures behind the kernels' comments").
    None if not found (the dispatcher is then called as usual).
    """
    sig = tuple(dispatcher.typeof_pyval(a) for a in args)
    cres = dispatcher.overloads.get(sig)
    return None if cres is None else cres.entry_point


class _State:
    """All arrays of a run, owned in one place and passed to the kernel."""

    def __init__(self, scene: Scene, initial: InitialState | None = None):
        n = scene.n_particles
        self.scene = scene
        if initial is None:
            x = initial_positions(scene)
            u = np.zeros((n, 2))
            w = np.zeros(n)
        else:
            x, u, w = initial.arrays(n)
        self.flow = scene.flow
        cap = scene.pair_capacity
        self.nl = VerletList(n, cap)
        self.nl.rebuild(x, scene.Lx, scene.Ly, scene.list_cutoff)
        self.particles = ig.Particles(
            x=x,
            u=u,
            w=w,
            uf=np.zeros((n, 2)),
            F=np.zeros((n, 2)),
            T=np.zeros(n),
            x_ref=x.copy(),
            flow_scratch=self.flow.scratch(n),
        )
        nl = self.nl
        self.lists = ig.PairLists(
            start=nl.start,
            nbr=nl.nbr,
            shift=nl.shift,
            spring=nl.spring,
            kn=nl.kn,
            lub_i=np.zeros(cap, np.int64),
            lub_j=np.zeros(cap, np.int64),
            lub_n=np.zeros((cap, 2)),
            lub_fac=np.zeros(cap),
        )
        self.step = ig.step_params(scene)
        self.pair = pair_model(scene)
        # the kernels' compiled specializations, found at their first call
        self._advance: Callable | None = None
        self._forces: Callable | None = None
        self.info = np.zeros(ig.N_INFO, np.int64)
        self.info[ig.I_N_PAIRS] = self.nl.n_pairs
        self.stats = np.zeros(1)
        n_lub = ig.evaluate(self.particles, self.lists, self.pair, self.flow, self.info, self.stats)
        self.info[ig.I_N_LUB] = max(n_lub, 0)
        if n_lub < 0:
            raise SimulationError(
                "initial overlap beyond the bound",
                t=0.0,
                step=0,
                particles=(self.info[ig.I_P1], self.info[ig.I_P2]),
            )

    @property
    def x(self) -> np.ndarray:
        return self.particles.x

    @property
    def u(self) -> np.ndarray:
        return self.particles.u

    @property
    def w(self) -> np.ndarray:
        return self.particles.w

    def advance(self, n_steps: int) -> int:
        args = (n_steps, self.particles, self.lists, self.step, self.pair, self.flow)
        if self._advance is not None:
            self._advance(*args, self.info, self.stats)
        else:
            ig.advance(*args, self.info, self.stats)
            self._advance = _compiled(ig.advance, (*args, self.info, self.stats)) or ig.advance
        return int(self.info[ig.I_STEPS])

    def labels(self) -> tuple[np.ndarray, int]:
        labels = np.empty(len(self.x), np.int64)
        nl = self.nl
        n_f = label_from_pairs(self.x, nl.start, nl.nbr, nl.shift, self.scene.bond_distance, labels)
        return labels, n_f

    def wrapped_positions(self) -> np.ndarray:
        L = np.array([self.scene.Lx, self.scene.Ly])
        return self.x - L * np.floor(self.x / L)

    def forces_on(self, i: int) -> np.ndarray:
        out = np.zeros((len(FORCE_COMPONENTS), 2))
        args = (i, self.particles, self.lists, self.step, self.pair, out)
        if self._forces is not None:
            self._forces(*args)
        else:
            force_components(*args)
            self._forces = _compiled(force_components, args) or force_components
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


class Run:
    """One run that can be advanced frame by frame and continued.

    The engine state (:class:`_State`: positions, velocities, angular
    velocities, the neighbour list with its contact springs, the kernels'
    counters) lives as long as the Run, so :meth:`advance_to` called again
    continues the same trajectory from its last state: a run to frame a then
    continued to frame b is bitwise the run straight to b (tested). Frames
    are at k * steps_per_sample * dt, as in :func:`simulate`.
    """

    def __init__(
        self,
        scene: Scene,
        *,
        initial: InitialState | None = None,
        progress: ProgressFn | None = None,
        should_stop: StopFn | None = None,
    ):
        self.wall0 = time.perf_counter()
        self.scene = scene
        self.st = _State(scene, initial)
        self.progress = progress
        self.should_stop = should_stop
        n = scene.n_particles
        self.n = n
        self.dt = scene.time_step
        self.per_sample = scene.steps_per_sample
        self.chunk = max(1, min(self.per_sample, CHUNK_PARTICLE_STEPS // max(n, 1)))
        self.binary = scene.kind == "binary"
        self.steps = 0
        self.frames = 0
        self.completed = True
        #: steps at which progress() reports fraction 1 (the caller may move it)
        self.total_steps = scene.n_steps
        #: the recorded frames: pos, vel, omg, lab, n_f (and forces, gap)
        self._a: dict[str, np.ndarray] = {}
        self._grow(scene.n_samples + 1)
        self._record(0)
        self.frames = 1

    def _grow(self, n_frames: int) -> None:
        n = self.n
        shapes = {
            "pos": ((n, 2), np.float64),
            "vel": ((n, 2), np.float64),
            "omg": ((n,), np.float64),
            "lab": ((n,), np.int32),
            "n_f": ((), np.int32),
        }
        if self.binary:
            shapes["forces"] = ((len(FORCE_COMPONENTS), 2), np.float64)
        if n == 2:
            shapes["gap"] = ((), np.float64)
        for name, (shape, dtype) in shapes.items():
            new = np.empty((n_frames, *shape), dtype)
            old = self._a.get(name)
            if old is not None:
                new[: self.frames] = old[: self.frames]
            self._a[name] = new
        self.capacity = n_frames

    def _record(self, frame: int) -> None:
        st = self.st
        self._a["pos"][frame] = st.wrapped_positions()
        self._a["vel"][frame] = st.u
        self._a["omg"][frame] = st.w
        labels, count = st.labels()
        self._a["lab"][frame] = labels
        self._a["n_f"][frame] = count
        if self.binary:
            self._a["forces"][frame] = st.forces_on(0)
        if self.n == 2:
            self._a["gap"][frame] = st.gap()

    @property
    def t(self) -> float:
        return self.steps * self.dt

    def frame_time(self, frame: int) -> float:
        return frame * self.per_sample * self.dt

    def advance_to(self, n_frames: int) -> bool:
        """Advance until ``n_frames`` frames (t = 0 included) are recorded.

        Returns False when should_stop() ended it early (then ``completed``
        is False and no further advance is possible).
        """
        if not self.completed:
            return False
        if n_frames > self.capacity:
            self._grow(max(n_frames, int(self.capacity * 1.25) + 1))
        st = self.st
        for frame in range(self.frames, n_frames):
            left = self.per_sample
            while left > 0:
                todo = min(self.chunk, left)
                done = st.advance(todo)
                self.steps += done
                status = int(st.info[ig.I_STATUS])
                if status != ig.STATUS_OK:
                    _raise_status(st, status, self.steps * self.dt, self.steps)
                left -= done
                if self.progress is not None:
                    self.progress(min(self.steps / self.total_steps, 1.0), self.steps * self.dt)
                if self.should_stop is not None and left > 0 and self.should_stop():
                    self.completed = False
                    return False
            st.check_finite(self.steps * self.dt, self.steps)
            self._record(frame)
            self.frames += 1
            if self.should_stop is not None and frame < n_frames - 1 and self.should_stop():
                self.completed = False
                return False
        return True

    def t_grid(self) -> np.ndarray:
        return np.arange(self.frames) * (self.per_sample * self.dt)

    def n_f(self) -> np.ndarray:
        return self._a["n_f"][: self.frames]

    def result(self, continuation: dict | None = None) -> Result:
        """The Result of the frames so far (arrays are copies: the Run may go on)."""
        k = self.frames
        wall = time.perf_counter() - self.wall0
        st = self.st
        stats = {
            "steps": self.steps,
            "dt": self.dt,
            "neighbor_rebuilds": int(st.info[ig.I_REBUILDS]),
            "max_overlap": float(st.stats[0] / self.scene.D),
            "wall_seconds": wall,
            "particle_steps": self.n * self.steps,
            "particle_steps_per_second": self.n * self.steps / wall if wall > 0 else math.nan,
        }
        return Result(
            scene=self.scene,
            t=self.t_grid(),
            positions=self._a["pos"][:k].copy(),
            velocities=self._a["vel"][:k].copy(),
            omega=self._a["omg"][:k].copy(),
            labels=self._a["lab"][:k].copy(),
            n_f=self._a["n_f"][:k].copy(),
            forces=None
            if not self.binary
            else {c: self._a["forces"][:k, i].copy() for i, c in enumerate(FORCE_COMPONENTS)},
            gap=None if self.n != 2 else self._a["gap"][:k].copy(),
            completed=self.completed,
            stats=stats,
            continuation=continuation,
        )


def simulate(
    scene: Scene,
    *,
    progress: ProgressFn | None = None,
    should_stop: StopFn | None = None,
    initial: InitialState | None = None,
) -> Result:
    """Run a scene to its t_end (one fixed-length run) and return its sampled trajectory.

    progress(fraction, t) is called after every chunk; should_stop() is polled
    after every chunk and, when true, ends the run early with
    ``result.completed = False``. Raises SimulationError on NaN/inf or an
    overlap above scene.max_overlap * D. Bitwise deterministic for a scene.
    A scene with ``settle`` is refused (ValueError): whether to go on past
    t_end is the settling test's judgement, made above the engine by
    :func:`floclab.engine.simulate` (:mod:`floclab.engine.analysis.continuation`),
    which runs every scene as it asks.
    """
    if not isinstance(scene, Scene):
        scene = Scene.model_validate(scene)
    if scene.settle is not None:
        raise ValueError(
            "engine.dem.runner.simulate runs a scene to its t_end only; a scene with "
            "'settle' runs through floclab.engine.simulate (engine.analysis.continuation)"
        )
    run = Run(scene, initial=initial, progress=progress, should_stop=should_stop)
    run.advance_to(scene.n_samples + 1)
    return run.result()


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
