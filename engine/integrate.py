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
  for them to one; the measured order is in tests/engine/test_convergence.py
  and the README.

The kernel runs whole steps without returning to Python and rebuilds the
Verlet list itself when a particle has moved more than half the skin.
Status codes come back in `info` (see the STATUS_* constants); the caller
turns them into SimulationError.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .flow import INV_PI, sincospi
from .forces import (
    cohesion,
    hertz_normal,
    lubrication_normal_rate,
    lubrication_tangential,
    tangential_spring,
)
from .neighbors import rebuild_list

# indices into the float parameter array `prm`
P_DT = 0
P_ST = 1
P_W = 2
P_MASS = 3
P_INERTIA = 4
P_D = 5
P_ZETA_MIN = 6
P_LUB = 7
P_LAM = 8
P_CO = 9
P_KN = 10
P_DN = 11
P_KT = 12
P_DT_DAMP = 13
P_FRICTION = 14
P_U_FLOOR = 15
P_MAX_OVERLAP = 16
P_LX = 17
P_LY = 18
P_RC_LIST = 19
P_HALF_SKIN = 20
P_K2_SLOPE = 21
N_PRM = 22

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


@njit(inline="always", cache=True)
def pair_forces(
    x,
    u,
    w,
    F,
    T,
    start,
    nbr,
    shift,
    spring,
    kn_pair,
    lub_i,
    lub_j,
    lub_n,
    lub_fac,
    prm,
    do_contact,
    do_friction,
    do_lub,
    do_coh,
    info,
    stats,
):
    """Pair forces and torques of the current state into F (N,2), T (N,).

    Also fills the list of lubricated pairs (lub_i, lub_j, lub_n, lub_fac)
    used by the exact normal-lubrication sweeps, advances the tangential
    springs by dt, starts and ends contacts (kn_pair[k] holds the Hertz
    stiffness of pair k's current contact, 0 when not in contact). Returns the number of lubricated
    pairs, or -1 with info[I_STATUS] set when an overlap exceeds the bound.
    stats[0] keeps the largest overlap seen (absolute).
    """
    n = x.shape[0]
    dt = prm[P_DT]
    D = prm[P_D]
    R = 0.5 * D
    zeta_min = prm[P_ZETA_MIN]
    h = prm[P_LUB]
    lam = prm[P_LAM]
    Co = prm[P_CO]
    St = prm[P_ST]
    kn_coef = prm[P_KN]
    d_n = prm[P_DN]
    k_t = prm[P_KT]
    d_t = prm[P_DT_DAMP]
    mu_f = prm[P_FRICTION]
    u_floor = prm[P_U_FLOOR]
    max_overlap = prm[P_MAX_OVERLAP]
    k2_slope = prm[P_K2_SLOPE]
    half_m_over_st = 0.5 * prm[P_MASS] / St
    half_dt = 0.5 * dt
    reach = 0.0
    if do_contact:
        reach = zeta_min
    if do_lub and h > reach:
        reach = h
    if do_coh and lam > reach:
        reach = lam
    coh_contact = cohesion(zeta_min, lam, Co)
    r_int = D + reach
    r_int2 = r_int * r_int
    max_delta = stats[0]
    for i in range(n):
        F[i, 0] = 0.0
        F[i, 1] = 0.0
        T[i] = 0.0
    n_lub = 0
    for i in range(n):
        xi = x[i, 0]
        yi = x[i, 1]
        ui = u[i, 0]
        vi = u[i, 1]
        wi = w[i]
        fxi = 0.0
        fyi = 0.0
        ti = 0.0
        for k in range(start[i], start[i + 1]):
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
            fn = 0.0  # along +n, on i
            ft = 0.0  # along t, on i
            if zeta <= zeta_min:
                if do_contact:
                    delta = zeta_min - zeta
                    if delta > max_delta:
                        max_delta = delta
                    if delta > max_overlap:
                        info[I_STATUS] = STATUS_OVERLAP
                        info[I_P1] = i
                        info[I_P2] = j
                        stats[0] = max_delta
                        return -1
                    kn = kn_pair[k]
                    if kn == 0.0:
                        # first step of this contact: the approach speed u_in
                        # (floored) sets the stiffness for the contact's life
                        kn = kn_coef / math.sqrt(gn if gn > u_floor else u_floor)
                        kn_pair[k] = kn
                        spring[k] = 0.0
                    fnc = hertz_normal(delta, gn, kn, d_n)
                    fn -= fnc
                    if do_friction:
                        gct = gt + wt
                        spr = spring[k] + dt * gct
                        ftc, spr = tangential_spring(spr, gct, k_t, d_t, mu_f * abs(fnc))
                        spring[k] = spr
                        ft += ftc
                # Cohesion is held at its zeta_min value in contact (a
                # deliberate extension of the paper, docs/model.md §5.6);
                # lubrication acts for zeta > zeta_min only (docs/model.md §5.1).
                if do_coh:
                    fn += coh_contact
            else:
                if kn_pair[k] != 0.0:
                    kn_pair[k] = 0.0
                    spring[k] = 0.0
                if do_lub and zeta <= h:
                    ft += lubrication_tangential(zeta, gt, wt, half_m_over_st, D, k2_slope)
                    lub_i[n_lub] = i
                    lub_j[n_lub] = j
                    lub_n[n_lub, 0] = nx
                    lub_n[n_lub, 1] = ny
                    lub_fac[n_lub] = 1.0 - math.exp(-half_dt * lubrication_normal_rate(zeta, D, St))
                    n_lub += 1
                if do_coh and zeta <= lam:
                    fn += cohesion(zeta, lam, Co)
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
def lubrication_sweep(u, lub_i, lub_j, lub_n, lub_fac, n_lub, reverse):
    """Exact half-step of normal lubrication, pair by pair (Gauss-Seidel)."""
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
def fluid_velocity(x, uf, sin_pi, cos_pi):
    """u_f at every particle (docs/model.md §2), from sin and cos of pi times each coordinate.

    The sines and cosines are computed in one flat, branch-free loop over
    all 2N coordinates (scratch arrays sin_pi, cos_pi of length 2N), which
    the compiler vectorises; evaluating them particle by particle through
    the (N, 2) layout does not vectorise and was 4x slower (22 vs 5.5 ns a
    particle, measured). Same numbers as flow.cellular_velocity.
    """
    xf = x.reshape(-1)
    for k in range(xf.shape[0]):
        sin_pi[k], cos_pi[k] = sincospi(xf[k])
    for i in range(x.shape[0]):
        uf[i, 0] = INV_PI * sin_pi[2 * i] * cos_pi[2 * i + 1]
        uf[i, 1] = -INV_PI * cos_pi[2 * i] * sin_pi[2 * i + 1]


@njit(inline="always", cache=True)
def kick(u, w, F, T, a_m, a_i):
    for i in range(u.shape[0]):
        u[i, 0] += a_m * F[i, 0]
        u[i, 1] += a_m * F[i, 1]
        w[i] += a_i * T[i]


@njit(cache=True)
def advance(
    n_steps,
    x,
    u,
    w,
    uf,
    F,
    T,
    x_ref,
    sin_pi,
    cos_pi,
    start,
    nbr,
    shift,
    spring,
    kn_pair,
    lub_i,
    lub_j,
    lub_n,
    lub_fac,
    prm,
    do_contact,
    do_friction,
    do_lub,
    do_coh,
    info,
    stats,
):
    """Advance the state by n_steps complete steps (in place).

    On entry F, T, uf and the lubrication list must belong to the current x
    (call pair_forces once before the first chunk). info[I_STEPS] counts the
    steps done; on failure info[I_STATUS] != 0 and the state is that of the
    failing step. Returns nothing; everything is in the arrays.
    """
    n = x.shape[0]
    dt = prm[P_DT]
    St = prm[P_ST]
    W = prm[P_W]
    hdt_m = 0.5 * dt / prm[P_MASS]
    hdt_i = 0.5 * dt / prm[P_INERTIA]
    E = math.exp(-dt / St)
    E_half = math.exp(-0.5 * dt / St)
    Lx = prm[P_LX]
    Ly = prm[P_LY]
    rc_list = prm[P_RC_LIST]
    lim2 = prm[P_HALF_SKIN] * prm[P_HALF_SKIN]
    n_lub = info[I_N_LUB]
    n_pairs = info[I_N_PAIRS]
    info[I_STEPS] = 0
    if n_steps <= 0:
        return
    # first O half-step
    drag(u, uf, W, E_half)
    if n_lub > 0:
        lubrication_sweep(u, lub_i, lub_j, lub_n, lub_fac, n_lub, False)
    for step in range(n_steps):
        # B(dt/2) + A(dt) + fluid velocity at the new positions
        rebuild = False
        for i in range(n):
            u[i, 0] += hdt_m * F[i, 0]
            u[i, 1] += hdt_m * F[i, 1]
            w[i] += hdt_i * T[i]
            x[i, 0] += dt * u[i, 0]
            x[i, 1] += dt * u[i, 1]
            ex = x[i, 0] - x_ref[i, 0]
            ey = x[i, 1] - x_ref[i, 1]
            if not ex * ex + ey * ey < lim2:  # also true for NaN
                rebuild = True
        fluid_velocity(x, uf, sin_pi, cos_pi)
        if rebuild:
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
                    info[I_STEPS] = step + 1
                    return
            got = rebuild_list(x, Lx, Ly, rc_list, start, nbr, shift, spring, kn_pair, n_pairs)
            if got < 0:
                info[I_STATUS] = STATUS_CAPACITY
                info[I_P1] = -got
                info[I_STEPS] = step + 1
                return
            n_pairs = got
            info[I_N_PAIRS] = n_pairs
            info[I_REBUILDS] += 1
            x_ref[:, :] = x
        n_lub = pair_forces(
            x,
            u,
            w,
            F,
            T,
            start,
            nbr,
            shift,
            spring,
            kn_pair,
            lub_i,
            lub_j,
            lub_n,
            lub_fac,
            prm,
            do_contact,
            do_friction,
            do_lub,
            do_coh,
            info,
            stats,
        )
        if n_lub < 0:
            info[I_STEPS] = step + 1
            return
        kick(u, w, F, T, hdt_m, hdt_i)
        # O(dt/2) of this step merged with O(dt/2) of the next
        if n_lub > 0:
            lubrication_sweep(u, lub_i, lub_j, lub_n, lub_fac, n_lub, True)
        if step < n_steps - 1:
            drag(u, uf, W, E)
            if n_lub > 0:
                lubrication_sweep(u, lub_i, lub_j, lub_n, lub_fac, n_lub, False)
        else:
            drag(u, uf, W, E_half)
    info[I_N_LUB] = n_lub
    info[I_STEPS] = n_steps


def parameter_array(scene) -> np.ndarray:
    """The float parameters of the kernel for a Scene (see P_* indices)."""
    from .scene import FRICTION, K2_SLOPES

    c = scene.contact_coefficients()
    prm = np.zeros(N_PRM)
    prm[P_DT] = scene.time_step
    prm[P_ST] = scene.St
    prm[P_W] = scene.W
    prm[P_MASS] = scene.mass
    prm[P_INERTIA] = scene.inertia
    prm[P_D] = scene.D
    prm[P_ZETA_MIN] = scene.zeta_min
    prm[P_LUB] = scene.lub_range
    prm[P_LAM] = scene.coh_range
    prm[P_CO] = scene.Co
    prm[P_KN] = c["kn_coef"]
    prm[P_DN] = c["d_n"]
    prm[P_KT] = c["k_t"]
    prm[P_DT_DAMP] = c["d_t"]
    prm[P_FRICTION] = FRICTION
    prm[P_U_FLOOR] = scene.approach_speed_floor
    prm[P_MAX_OVERLAP] = scene.max_overlap * scene.D
    prm[P_LX] = scene.Lx
    prm[P_LY] = scene.Ly
    prm[P_RC_LIST] = scene.list_cutoff
    prm[P_HALF_SKIN] = 0.5 * scene.skin * scene.D
    prm[P_K2_SLOPE] = K2_SLOPES[scene.lub_k2]
    return prm
