"""Pair force laws (docs/model.md §5) as tiny pure functions of the pair geometry.

Each function returns a scalar along the pair's unit vectors: n points from
particle i to particle j, t = (-n_y, n_x). The pair kernel in integrate.py
composes them and applies force F on i and -F on j; the torque of a
tangential force f t on either particle is R f (both get the same sign, see
docs/model.md §4: R n x F_t on i and (-R n) x (-F_t) on j).

Conventions: gn = (u_i - u_j) . n (> 0 approaching), gt = (u_i - u_j) . t,
wt = R (omega_i + omega_j), gct = gt + wt the contact-point slip (docs/model.md §4).

These functions hold no state and allocate nothing; they are inlined into
the hot loop.
"""

from __future__ import annotations

import math

from numba import njit


@njit(inline="always", cache=True)
def hertz_normal(delta, gn, kn, dn):
    """Contact normal force on i along -n: k_n delta^(3/2) + d_n gn.

    delta = zeta_min - zeta > 0 is the overlap; k_n = kn_coef / sqrt(u_in).
    The result is the magnitude pushing i away from j (F_n = -value * n).
    """
    return kn * delta * math.sqrt(delta) + dn * gn


@njit(inline="always", cache=True)
def tangential_spring(spring, gct, kt, dt_damp, limit):
    """Tangential contact force along t, with the Coulomb limit.

    spring is the scalar tangential displacement xi_t . t (in 2-D the tangent
    plane is the line spanned by t, so "rotating the spring into the current
    tangent plane" keeps this scalar). Returns (f_t, spring_after): when the
    trial force exceeds limit = f |F_n| the contact slides, the force is
    limit in the trial's direction and the spring is reset so that
    k_t * spring = -f_t (the Coulomb limit), as in Biegert et al. (2017).
    """
    ft = -(kt * spring + dt_damp * gct)
    if abs(ft) > limit:
        ft = math.copysign(limit, ft)
        spring = -ft / kt
    return ft, spring


@njit(inline="always", cache=True)
def lubrication_normal_rate(zeta, D, St):
    """Relaxation rate of gn under normal lubrication, 1 / (4 St zeta / D).

    The force -m D gn / (8 St zeta) n on i (and its opposite on j) makes
    d gn / dt = -rate * gn for equal masses m; the integrator applies it
    exactly (gn *= exp(-rate dt)) because it is stiff.
    """
    return D / (4.0 * St * zeta)


@njit(inline="always", cache=True)
def lubrication_normal(zeta, gn, mass, D, St):
    """Normal lubrication force on i along n (Cox & Brenner): -m D gn / (8 St zeta)."""
    return -mass * D * gn / (8.0 * St * zeta)


@njit(inline="always", cache=True)
def lubrication_tangential(zeta, gt, wt, half_mass_over_st, D, k2_slope):
    """Tangential lubrication force on i along t: (m / 2St)(k1 gt + k2 wt).

    k1 = 0.53 ln(4 zeta/D) - 0.9588, k2 = k2_slope ln(4 zeta/D) - 0.2526 with
    k2_slope = +0.13 (the paper) or -2/15 (Goldman, Cox & Brenner 1967).
    """
    log4 = math.log(4.0 * zeta / D)
    k1 = 0.53 * log4 - 0.9588
    k2 = k2_slope * log4 - 0.2526
    return half_mass_over_st * (k1 * gt + k2 * wt)


@njit(inline="always", cache=True)
def cohesion(zeta, lam, Co):
    """Cohesive force on i along +n (attractive): 4 Co (zeta/lam)(1 - zeta/lam)."""
    s = zeta / lam
    return 4.0 * Co * s * (1.0 - s)


# Cohesion in contact (docs/model.md §5.6). The paper lists cohesion for zeta_min < zeta <= lambda
# only. Taken literally, the attraction (0.116 Co at zeta_min) vanishes the
# moment a contact starts while the Hertz force starts from zero: a pair that
# cohesion has pulled together then sits on a force discontinuity (pulled in
# outside, nothing pushing back inside) and chatters in and out of contact at
# a rate set by dt, every re-entry starting a fresh contact whose u_in and
# tangential spring, which the model keeps for a contact's life, are reset.
# Friction could then never hold a floc together. Van der Waals attraction
# does not switch off at contact, so floclab holds the cohesive force at its
# zeta_min value for zeta <= zeta_min (the kernel adds cohesion(zeta_min,...)):
# the force is continuous and a resting contact is a smooth Hertz/cohesion
# balance.
