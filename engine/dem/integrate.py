"""The time stepper: Strang splitting with exact drag and exact normal lubrication.

Equations (docs/model.md §3), per particle i of mass m and inertia I:

    du/dt = -(u - u_f(x) - W e_g) / St + F_pair / m,    dx/dt = u
    d omega/dt = T_pair / I

Scheme, for one step of length dt (symmetric, so formally second order in
dt for position-only forces):

    O(dt/2)  drag, exact:        u <- v_s + (u - v_s) exp(-dt/2St),
                                 v_s = u_f(x) + W e_g (x frozen)
             normal lubrication, exact per pair (Shardlow splitting):
                                 gn <- gn exp(-dt/2 * D/(4 St zeta)),
                                 the change split equally, +-n, so
                                 momentum is conserved to round-off
    B(dt/2)  kick with the pair forces F, T (contact, cohesion, tangential
             lubrication) of the current positions
    A(dt)    drift x <- x + dt u, then the fluid velocity at the new x
    B(dt/2)  new pair forces, kick
    O(dt/2)  the same as the first O, pair sweep in reverse order

Consecutive O half-steps inside a chunk merge into one exact drag step of dt
between two lubrication half-sweeps; sampled states are always taken after a
complete step. Why this scheme:

* drag (relaxation time St >= 0.01) and normal lubrication (pair relaxation
  4 St zeta / D, down to 6e-5 at zeta_min and St = 0.01) are integrated
  exactly, so neither limits dt: the step resolves only the collision
  (dt = T_c / substeps) and the explicit tangential lubrication, whose
  stability limit the Scene checks (Scene.explicit_stability_limit);
* the Hamiltonian part (B A B) is velocity Verlet, symplectic, so a Hertz
  collision conserves energy up to the physical damping and the
  restitution coefficient comes out right at modest substeps;
* velocity-dependent forces (contact damping, tangential spring, tangential
  lubrication) use the half-step velocity, which lowers the formal order
  for them to one; the measured order is in tests/engine/dem/test_convergence.py
  and the README.

The kernel runs whole steps without returning to Python and rebuilds the
Verlet list itself when a particle has moved more than half the skin.
Status codes come back in `info` (see the STATUS_* constants); the caller
turns them into SimulationError. What two particles do to each other is
forces.pair_interaction (the same composition the diagnostics use); the
fluid velocity is the scene's flow record, evaluated by flow.velocity_field.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from floclab.engine.dem.flow import velocity_field
from floclab.engine.dem.forces import explicit_force, pair_interaction
from floclab.engine.dem.neighbors import rebuild_list
from numba import njit

# indices into the int64 array `info`
I_STATUS = 0
I_STEPS = 1
I_P1 = 2
I_P2 = 3
I_REBUILDS = 4
I_N_PAIRS = 5
I_N_LUB = 6
N_INFO = 7

STATUS_OK = 0
STATUS_OVERLAP = 1
STATUS_NOT_FINITE = 2
STATUS_CAPACITY = 3


class StepParams(NamedTuple):
    """Parameters of the time step that are not the pair model's."""

    dt: float
    St: float
    W: float  # settling velocity (gravity along -y)
    mass: float
    inertia: float
    Lx: float
    Ly: float
    list_cutoff: float  # centre distance of the Verlet list
    half_skin: float  # displacement that triggers a rebuild


def step_params(scene) -> StepParams:
    return StepParams(
        dt=scene.time_step,
        St=scene.St,
        W=scene.W,
        mass=scene.mass,
        inertia=scene.inertia,
        Lx=scene.Lx,
        Ly=scene.Ly,
        list_cutoff=scene.list_cutoff,
        half_skin=0.5 * scene.skin * scene.D,
    )


class Particles(NamedTuple):
    """Per-particle arrays of a run: positions x (N, 2) (unwrapped between
    rebuilds), velocities u (N, 2), omega w (N,), the fluid velocity uf (N, 2),
    pair forces F (N, 2) and torques T (N,), the positions at the last list
    build x_ref (N, 2), and the flow's scratch space."""

    x: np.ndarray
    u: np.ndarray
    w: np.ndarray
    uf: np.ndarray
    F: np.ndarray
    T: np.ndarray
    x_ref: np.ndarray
    flow_scratch: np.ndarray


class PairLists(NamedTuple):
    """The Verlet half list (CSR: start, nbr, image shift) with each pair's
    contact state (tangential spring, Hertz stiffness kn; kn = 0: no
    contact), and the lubricated pairs of the last force evaluation (i, j,
    unit vector n, and the factor 1 - exp(-dt/2 rate) of the exact sweep)."""

    start: np.ndarray
    nbr: np.ndarray
    shift: np.ndarray
    spring: np.ndarray
    kn: np.ndarray
    lub_i: np.ndarray
    lub_j: np.ndarray
    lub_n: np.ndarray
    lub_fac: np.ndarray


@njit(inline="always", cache=True)
def pair_forces(x, u, w, F, T, lists, pair, info, stats):
    """Pair forces and torques of the current state into F (N,2), T (N,).

    Also fills the list of lubricated pairs used by the exact
    normal-lubrication sweeps and keeps each pair's contact state (see
    forces.pair_interaction). Returns the number of lubricated pairs, or -1
    with info[I_STATUS] set when an overlap exceeds the bound. stats[0] keeps
    the largest overlap seen (absolute).

    A row without partners is skipped before its particle's state is read
    (at N = 10 000 from the random start two thirds of the rows are empty;
    what the skip saves: docs/numerics.md, "The figures behind the kernels'
    comments"). It adds nothing to F[i], which
    is then +0.0 or a nonzero sum, so skipping its "+= 0.0" changes no bit.
    """
    start = lists.start
    nbr = lists.nbr
    shift = lists.shift
    spring = lists.spring
    kn_pair = lists.kn
    lub_i = lists.lub_i
    lub_j = lists.lub_j
    lub_n = lists.lub_n
    lub_fac = lists.lub_fac
    n = x.shape[0]
    D = pair.D
    R = pair.R
    half_dt = 0.5 * pair.dt
    r_int2 = pair.interaction_distance2
    max_delta = stats[0]
    for i in range(n):
        F[i, 0] = 0.0
        F[i, 1] = 0.0
        T[i] = 0.0
    n_lub = 0
    for i in range(n):
        k0 = start[i]
        k1 = start[i + 1]
        if k0 == k1:
            continue
        xi = x[i, 0]
        yi = x[i, 1]
        ui = u[i, 0]
        vi = u[i, 1]
        wi = w[i]
        fxi = 0.0
        fyi = 0.0
        ti = 0.0
        for k in range(k0, k1):
            j = nbr[k]
            dx = x[j, 0] - xi + shift[k, 0]
            dy = x[j, 1] - yi + shift[k, 1]
            d2 = dx * dx + dy * dy
            if d2 >= r_int2:
                if kn_pair[k] != 0.0:
                    kn_pair[k] = 0.0
                    spring[k] = 0.0
                continue
            d = math.sqrt(d2)
            inv_d = 1.0 / d
            nx = dx * inv_d
            ny = dy * inv_d
            zeta = d - D
            gx = ui - u[j, 0]
            gy = vi - u[j, 1]
            gn = gx * nx + gy * ny
            gt = gy * nx - gx * ny
            wt = R * (wi + w[j])
            kn_old = kn_pair[k]
            terms = pair_interaction(zeta, gn, gt, wt, kn_old, spring[k], pair, True)
            if terms.overlap > max_delta:
                max_delta = terms.overlap
            if terms.overlap > pair.max_overlap:
                info[I_STATUS] = STATUS_OVERLAP
                info[I_P1] = i
                info[I_P2] = j
                stats[0] = max_delta
                return -1
            if terms.kn != 0.0 or kn_old != 0.0:  # in contact, or just out of it
                kn_pair[k] = terms.kn
                spring[k] = terms.spring
            if terms.lubrication_rate > 0.0:
                lub_i[n_lub] = i
                lub_j[n_lub] = j
                lub_n[n_lub, 0] = nx
                lub_n[n_lub, 1] = ny
                lub_fac[n_lub] = 1.0 - math.exp(-half_dt * terms.lubrication_rate)
                n_lub += 1
            fn, ft = explicit_force(terms)  # on i, along n and t
            fx = fn * nx - ft * ny
            fy = fn * ny + ft * nx
            fxi += fx
            fyi += fy
            F[j, 0] -= fx
            F[j, 1] -= fy
            tq = R * ft
            ti += tq
            T[j] += tq
        F[i, 0] += fxi
        F[i, 1] += fyi
        T[i] += ti
    stats[0] = max_delta
    return n_lub


@njit(inline="always", cache=True)
def lubrication_sweep(u, lists, n_lub, reverse):
    """Exact half-step of normal lubrication, pair by pair (Gauss-Seidel)."""
    lub_i = lists.lub_i
    lub_j = lists.lub_j
    lub_n = lists.lub_n
    lub_fac = lists.lub_fac
    for q in range(n_lub):
        p = n_lub - 1 - q if reverse else q
        i = lub_i[p]
        j = lub_j[p]
        nx = lub_n[p, 0]
        ny = lub_n[p, 1]
        gn = (u[i, 0] - u[j, 0]) * nx + (u[i, 1] - u[j, 1]) * ny
        half = -0.5 * lub_fac[p] * gn
        u[i, 0] += half * nx
        u[i, 1] += half * ny
        u[j, 0] -= half * nx
        u[j, 1] -= half * ny


@njit(inline="always", cache=True)
def drag(u, uf, W, E):
    """Exact drag over a step with decay factor E = exp(-step/St)."""
    for i in range(u.shape[0]):
        u[i, 0] = uf[i, 0] + (u[i, 0] - uf[i, 0]) * E
        vs = uf[i, 1] - W
        u[i, 1] = vs + (u[i, 1] - vs) * E


@njit(inline="always", cache=True)
def kick(u, w, F, T, a_m, a_i):
    for i in range(u.shape[0]):
        u[i, 0] += a_m * F[i, 0]
        u[i, 1] += a_m * F[i, 1]
        w[i] += a_i * T[i]


@njit(cache=True)
def evaluate(state, lists, pair, flow, info, stats):
    """Fluid velocity and pair forces of the current state (before the first
    chunk, and for tests). Returns the number of lubricated pairs or -1."""
    velocity_field(flow, state.x, state.uf, state.flow_scratch)
    return pair_forces(state.x, state.u, state.w, state.F, state.T, lists, pair, info, stats)


@njit(cache=True)
def advance(n_steps, state, lists, step, pair, flow, info, stats):
    """Advance the state by n_steps complete steps (in place).

    On entry F, T, uf and the lubrication list must belong to the current x
    (call evaluate once before the first chunk). info[I_STEPS] counts the
    steps done; on failure info[I_STATUS] != 0 and the state is that of the
    failing step. Returns nothing; everything is in the arrays.
    """
    x = state.x
    u = state.u
    w = state.w
    uf = state.uf
    F = state.F
    T = state.T
    x_ref = state.x_ref
    n = x.shape[0]
    dt = step.dt
    St = step.St
    W = step.W
    hdt_m = 0.5 * dt / step.mass
    hdt_i = 0.5 * dt / step.inertia
    E = math.exp(-dt / St)
    E_half = math.exp(-0.5 * dt / St)
    Lx = step.Lx
    Ly = step.Ly
    rc_list = step.list_cutoff
    lim2 = step.half_skin * step.half_skin
    n_lub = info[I_N_LUB]
    n_pairs = info[I_N_PAIRS]
    info[I_STEPS] = 0
    if n_steps <= 0:
        return
    # first O half-step
    drag(u, uf, W, E_half)
    if n_lub > 0:
        lubrication_sweep(u, lists, n_lub, False)
    for step_k in range(n_steps):
        # B(dt/2) + A(dt) + fluid velocity at the new positions
        moved = 0  # particles beyond half the skin (or not finite)
        for i in range(n):
            u[i, 0] += hdt_m * F[i, 0]
            u[i, 1] += hdt_m * F[i, 1]
            w[i] += hdt_i * T[i]
            x[i, 0] += dt * u[i, 0]
            x[i, 1] += dt * u[i, 1]
            ex = x[i, 0] - x_ref[i, 0]
            ey = x[i, 1] - x_ref[i, 1]
            # a count, not a flag set in a branch, so the loop vectorises
            # (measured: docs/numerics.md, "The figures behind the kernels'
            # comments"); "not <" is also true for NaN
            moved += 0 if ex * ex + ey * ey < lim2 else 1
        velocity_field(flow, x, uf, state.flow_scratch)
        if moved > 0:
            for i in range(n):
                if not (
                    math.isfinite(x[i, 0])
                    and math.isfinite(x[i, 1])
                    and math.isfinite(u[i, 0])
                    and math.isfinite(u[i, 1])
                    and math.isfinite(w[i])
                ):
                    info[I_STATUS] = STATUS_NOT_FINITE
                    info[I_P1] = i
                    info[I_STEPS] = step_k + 1
                    return
            got = rebuild_list(
                x,
                Lx,
                Ly,
                rc_list,
                lists.start,
                lists.nbr,
                lists.shift,
                lists.spring,
                lists.kn,
                n_pairs,
            )
            if got < 0:
                info[I_STATUS] = STATUS_CAPACITY
                info[I_P1] = -got
                info[I_STEPS] = step_k + 1
                return
            n_pairs = got
            info[I_N_PAIRS] = n_pairs
            info[I_REBUILDS] += 1
            x_ref[:, :] = x
        n_lub = pair_forces(x, u, w, F, T, lists, pair, info, stats)
        if n_lub < 0:
            info[I_STEPS] = step_k + 1
            return
        kick(u, w, F, T, hdt_m, hdt_i)
        # O(dt/2) of this step merged with O(dt/2) of the next
        if n_lub > 0:
            lubrication_sweep(u, lists, n_lub, True)
        if step_k < n_steps - 1:
            drag(u, uf, W, E)
            if n_lub > 0:
                lubrication_sweep(u, lists, n_lub, False)
        else:
            drag(u, uf, W, E_half)
    info[I_N_LUB] = n_lub
    info[I_STEPS] = n_steps
