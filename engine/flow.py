"""The steady Taylor-Green cellular flow (SPEC section 2).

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


@njit(inline="always", cache=True)
def cellular_velocity(x, y):
    """Fluid velocity (u_f, v_f) at one point; units of U0."""
    sx = math.sin(math.pi * x)
    cx = math.cos(math.pi * x)
    sy = math.sin(math.pi * y)
    cy = math.cos(math.pi * y)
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
        (INV_PI * np.sin(np.pi * x) * np.cos(np.pi * y),
         -INV_PI * np.cos(np.pi * x) * np.sin(np.pi * y)),
        axis=-1,
    )


def stream_function(positions: np.ndarray) -> np.ndarray:
    """psi with u = d psi/dy, v = -d psi/dx: psi = sin(pi x) sin(pi y) / pi^2.

    Streamlines are level sets of psi: a tracer keeps psi constant.
    """
    p = np.asarray(positions, dtype=float)
    return np.sin(np.pi * p[..., 0]) * np.sin(np.pi * p[..., 1]) / math.pi**2
