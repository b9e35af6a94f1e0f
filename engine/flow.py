"""The steady Taylor-Green cellular flow (docs/model.md §2).

    u_f(x, y) =  (1/pi) sin(pi x) cos(pi y)
    v_f(x, y) = -(1/pi) cos(pi x) sin(pi y)

Four counter-rotating cells in the 2 x 2 box, period 2 in x and y, maximum
speed 1/pi, stagnation points at integer (x, y). Divergence-free. Positions may
be unwrapped (the engine keeps them so between neighbour-list rebuilds): the
field is periodic, so no wrapping is needed to evaluate it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

INV_PI = 1.0 / math.pi


# Minimax coefficients of sin and cos on [-pi/4, pi/4] (Cephes, S. Moshier):
# about 1 ulp there. The flow needs sin and cos of pi x and pi y for every
# particle at every step; libm's sin and cos cost ~8 ns a call and are the
# largest single cost of a step, so the engine reduces the argument once and
# evaluates both polynomials (no calls, no branches, ~4x faster).
# tests/engine/test_drag_and_flow.py checks it against math.sin/cos.
_S = (
    1.58962301576546568060e-10,
    -2.50507477628578072866e-8,
    2.75573136213857245213e-6,
    -1.98412698295895385996e-4,
    8.33333333332211858878e-3,
    -1.66666666666666307295e-1,
)
_C = (
    -1.13585365213876817300e-11,
    2.08757008419747316778e-9,
    -2.75573141792967388112e-7,
    2.48015872888517045348e-5,
    -1.38888888888730564116e-3,
    4.16666666666665929218e-2,
)


@njit(inline="always", cache=True)
def sincospi(x):
    """(sin(pi x), cos(pi x)) to about 1 ulp, for |x| below ~1e15.

    x = q/2 + r with q = round(2x) and |r| <= 1/4 exactly (Sterbenz), then
    sin and cos of pi r by polynomials and a rotation by q quarter turns.
    """
    q = math.floor(2.0 * x + 0.5)
    r = x - 0.5 * q
    t = math.pi * r
    z = t * t
    s = t + t * z * (((((_S[0] * z + _S[1]) * z + _S[2]) * z + _S[3]) * z + _S[4]) * z + _S[5])
    c = (
        1.0
        - 0.5 * z
        + z * z * (((((_C[0] * z + _C[1]) * z + _C[2]) * z + _C[3]) * z + _C[4]) * z + _C[5])
    )
    # rotate by q quarter turns, with float arithmetic only and no branches
    # (positions are random, so branches would be mispredicted half the time,
    # and float-only code lets the compiler vectorise the particle loop)
    h = 0.5 * q
    k2 = h - 2.0 * math.floor(0.5 * h)  # (q mod 4) / 2, in {0, 0.5, 1, 1.5}
    odd = 2.0 * (k2 - math.floor(k2))  # q mod 2
    sign = 1.0 - 2.0 * math.floor(k2)  # +1 for q mod 4 in {0, 1}, else -1
    s1 = s + odd * (c - s)
    c1 = c - odd * (c + s)
    return sign * s1, sign * c1


@njit(inline="always", cache=True)
def cellular_velocity(x, y):
    """Fluid velocity (u_f, v_f) at one point; units of U0."""
    sx, cx = sincospi(x)
    sy, cy = sincospi(y)
    return INV_PI * sx * cy, -INV_PI * cx * sy


@njit(cache=True)
def cellular_velocity_field(positions, out):
    """Fill out (N, 2) with the fluid velocity at positions (N, 2)."""
    for i in range(positions.shape[0]):
        out[i, 0], out[i, 1] = cellular_velocity(positions[i, 0], positions[i, 1])
    return out


def velocity(positions: np.ndarray) -> np.ndarray:
    """Fluid velocity at an (N, 2) array of points (plain NumPy, for analysis)."""
    p = np.asarray(positions, dtype=float)
    x, y = p[..., 0], p[..., 1]
    return np.stack(
        (
            INV_PI * np.sin(np.pi * x) * np.cos(np.pi * y),
            -INV_PI * np.cos(np.pi * x) * np.sin(np.pi * y),
        ),
        axis=-1,
    )


def stream_function(positions: np.ndarray) -> np.ndarray:
    """psi with u = d psi/dy, v = -d psi/dx: psi = sin(pi x) sin(pi y) / pi^2.

    Streamlines are level sets of psi: a tracer keeps psi constant.
    """
    p = np.asarray(positions, dtype=float)
    return np.sin(np.pi * p[..., 0]) * np.sin(np.pi * p[..., 1]) / math.pi**2
