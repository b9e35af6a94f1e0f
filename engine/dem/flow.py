"""The carrier flow, one pluggable piece (docs/model.md §2).

A flow is a small NamedTuple record (its parameters, which numba passes to
the kernels by value) whose class also states the flow's geometry: its
``period`` (the box must hold a whole number of periods, checked by the
Scene) and a ``stagnation_point`` where the strain pulls two particles apart
along x (the binary scene's placement). Its velocity field is one numba
function registered with :func:`register_flow`; the stepper calls
:func:`velocity_field`, which numba resolves at compile time to the
registered implementation of the record's class (no cost over a direct
call, and numba's on-disk cache keeps working, which passing a compiled
function as an argument or closing over it would not).

Positions may be unwrapped (the engine keeps them so between
neighbour-list rebuilds): a flow must be periodic, so no wrapping is needed
to evaluate it.

Adding a flow: its record class, its field function (same signature as
``_cellular_field``), ``register_flow(cls, field)``, and the Scene's choice
of it (``Scene.flow``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
from numba import njit, types
from numba.extending import overload

INV_PI = 1.0 / math.pi


# Minimax coefficients of sin and cos on [-pi/4, pi/4] (Cephes, S. Moshier):
# about 1 ulp there. The flow needs sin and cos of pi x and pi y for every
# particle at every step; libm's sin and cos were the largest single cost of
# a step, so the engine reduces the argument once and evaluates both
# polynomials (no calls, no branches; what it saves: `floclab bench calls`,
# docs/numerics.md, "The figures behind the kernels' comments").
# tests/engine/dem/test_drag_and_flow.py checks it against math.sin/cos.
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
    q = np.floor(2.0 * x + 0.5)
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
    k2 = h - 2.0 * np.floor(0.5 * h)  # (q mod 4) / 2, in {0, 0.5, 1, 1.5}
    odd = 2.0 * (k2 - np.floor(k2))  # q mod 2
    sign = 1.0 - 2.0 * np.floor(k2)  # +1 for q mod 4 in {0, 1}, else -1
    s1 = s + odd * (c - s)
    c1 = c - odd * (c + s)
    return sign * s1, sign * c1


class CellularFlow(NamedTuple):
    """The steady Taylor-Green cellular flow (docs/model.md §2.1):

        u_f(x, y) =  U sin(pi x) cos(pi y)
        v_f(x, y) = -U cos(pi x) sin(pi y),   U = 1/pi in units of U0

    Four counter-rotating cells in the 2 x 2 box, divergence-free, stream
    function psi = U sin(pi x) sin(pi y) / pi, stagnation points at the
    integer points.
    """

    speed: float = INV_PI

    @property
    def period(self) -> tuple[float, float]:
        """Spatial period in x and y (the box sides must be multiples of it)."""
        return (2.0, 2.0)

    @property
    def stagnation_point(self) -> tuple[float, float]:
        """A hyperbolic stagnation point whose strain separates a pair along x."""
        return (1.0, 1.0)

    def scratch(self, n: int) -> np.ndarray:
        """Work space of the field evaluation for n particles."""
        return np.zeros((2, 2 * n))

    def stream_function(self, positions: np.ndarray) -> np.ndarray:
        """psi with u = d psi/dy, v = -d psi/dx; a tracer keeps psi constant."""
        p = np.asarray(positions, dtype=float)
        return self.speed * np.sin(np.pi * p[..., 0]) * np.sin(np.pi * p[..., 1]) / math.pi


@njit(inline="always", cache=True)
def _cellular_field(flow, x, uf, scratch):
    """u_f at every particle of x (N, 2) into uf (N, 2); x C-contiguous.

    The sines and cosines are computed in one flat, branch-free loop over all
    2N coordinates (scratch rows of length 2N), which the compiler
    vectorises; evaluating them particle by particle through the (N, 2)
    layout does not vectorise and was several times slower (measured:
    docs/numerics.md, "The figures behind the kernels' comments").
    """
    xf = x.reshape(-1)
    sin_pi = scratch[0]
    cos_pi = scratch[1]
    for k in range(xf.shape[0]):
        sin_pi[k], cos_pi[k] = sincospi(xf[k])
    for i in range(x.shape[0]):
        uf[i, 0] = flow.speed * sin_pi[2 * i] * cos_pi[2 * i + 1]
        uf[i, 1] = -flow.speed * cos_pi[2 * i] * sin_pi[2 * i + 1]


#: flow record class -> its compiled field function (flow, x, uf, scratch)
_FIELDS: dict[type, Any] = {}


def register_flow(cls: type, field: Callable[..., None]) -> None:
    """Make ``velocity_field`` evaluate records of class ``cls`` with ``field``
    (an ``@njit(inline="always", cache=True)`` function)."""
    _FIELDS[cls] = field


def velocity_field(flow, x, uf, scratch):
    """Fill uf (N, 2) with the fluid velocity of ``flow`` at x (N, 2).

    Callable from Python and from numba kernels alike.
    """
    _FIELDS[type(flow)](flow, x, uf, scratch)


@overload(velocity_field, inline="always")
def _velocity_field_numba(flow, x, uf, scratch):
    if isinstance(flow, types.BaseNamedTuple) and flow.instance_class in _FIELDS:
        field = _FIELDS[flow.instance_class]

        def impl(flow, x, uf, scratch):
            field(flow, x, uf, scratch)

        return impl
    return None


register_flow(CellularFlow, _cellular_field)


def velocity(positions: np.ndarray, flow: Any = None) -> np.ndarray:
    """Fluid velocity at an (..., 2) array of points (for analysis and tests),
    by the same implementation the engine steps with."""
    flow = CellularFlow() if flow is None else flow
    p = np.ascontiguousarray(np.asarray(positions, dtype=float))
    x = p.reshape(-1, 2)
    out = np.empty_like(x)
    velocity_field(flow, x, out, flow.scratch(len(x)))
    return out.reshape(p.shape)


def stream_function(positions: np.ndarray) -> np.ndarray:
    """The cellular flow's stream function at (..., 2) points."""
    return CellularFlow().stream_function(positions)
