"""Physical units <-> the dimensionless inputs of the cellular-flow model.

docs/model.md §10.2 ("Physical units"). For a turbulent flow of shear rate G the
vortex size L is the Kolmogorov length and U0 a quarter of the Kolmogorov
velocity:

    L  = eta = (mu / (rho_f G))^(1/2)            [m]
    U0 = G eta / 4                               [m/s]
    T  = L / U0 = 4 / G                          [s]   (t = t_phys / T)

and the dimensionless inputs follow from their definitions (docs/model.md §1.2):

    D     = D_p / L
    rho_s = rho_p / rho_f
    St    = U0 rho_p D_p^2 / (18 L mu)           (= rho_s D^2 / 72, see below)
    Co    = A_H D_p / (16 lambda zeta_0) / (rho_f U0^2 L^2)
            with lambda = D_p / 20, zeta_0 = 0.00025 D_p, so
          = A_H / (2e-4 D_p rho_f U0^2 L^2)
    W     = v_s / U0, v_s = (rho_p - rho_f) g D_p^2 / (18 mu) (Stokes), unless
            W is given
    phi   = c / rho_p                            (see "concentration" below)

Because L^2 = mu / (rho_f G) and U0 = G L / 4, the Stokes number is not an
independent input in physical units: St = rho_s D^2 / 72 exactly. Natural
muds (D ~ 0.01-0.1, rho_s ~ 2.6) therefore sit at St ~ 1e-6-1e-3, below the
paper's Table 1 range (0.01-9): the fitted law is then an extrapolation, and
the calibration coefficients a1, a2 of the paper absorb it.

Concentration -> pseudo volume fraction (decision). The model's pseudo
volume fraction phi = pi N D^3 / (6 Lx Ly D) is the volume of the N spheres
divided by the volume of a slab of the box area and one particle diameter
thick: it *is* the 3-D volume fraction of a monolayer of particles. We
therefore identify it with the volume concentration of the suspension,

    phi = c / rho_p          (c in kg/m^3, i.e. g/l; rho_p in kg/m^3),

the natural reading of the paper, and the one with which its calibration
(a1 = 500, a2 = 35 on Tran et al.'s 50 mg/l case) gives floc sizes near the
measured ~90 um. A second mapping, ``"spacing"``, is selectable: it matches
the mean inter-particle distance of the 3-D suspension, n^(-1/3) with
n = 6 phi_v / (pi D_p^3), to that of the 2-D layer, (Lx Ly / N)^(1/2), which
gives phi = (pi / 6)^(1/3) phi_v^(2/3). It is offered for sensitivity
studies only; every default in floclab uses ``"volume"``.

All functions are vectorised: any argument may be a numpy array and the
results broadcast. Invalid input raises ValueError naming the argument.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

#: standard gravity [m/s^2]
GRAVITY = 9.80665
#: cohesion range and minimum separation as fractions of D_p (docs/model.md §1.4, §5.6)
LAMBDA_OVER_DP = 0.05
ZETA0_OVER_DP = 0.00025
#: Co = A_H / (CO_FACTOR D_p rho_f U0^2 L^2); 16 * 0.05 * 0.00025 = 2e-4
CO_FACTOR = 16.0 * LAMBDA_OVER_DP * ZETA0_OVER_DP

CToPhi = Literal["volume", "spacing"]


def _positive(name: str, value, *, allow_zero: bool = False) -> np.ndarray:
    """Return ``value`` as a float array; raise ValueError naming ``name`` if bad."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:  # a scalar: plain float tests (np.all costs more than the check)
        x = float(arr)
        if not math.isfinite(x):
            raise ValueError(f"{name} must be finite, got {value!r}")
        if (x < 0) if allow_zero else (x <= 0):
            sign = "non-negative" if allow_zero else "positive"
            raise ValueError(f"{name} must be {sign}, got {x!r}")
        return arr
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    bad = arr < 0 if allow_zero else arr <= 0
    if np.any(bad):
        sign = "non-negative" if allow_zero else "positive"
        first = arr[bad].flat[0] if arr.ndim else float(arr)
        raise ValueError(f"{name} must be {sign}, got {first!r}")
    return arr


def _out(arr: np.ndarray):
    """Scalars in, Python floats out; arrays stay arrays."""
    return float(arr) if np.ndim(arr) == 0 else arr


def water_properties(temperature_c: float = 20.0) -> dict[str, float]:
    """Density [kg/m^3] and dynamic viscosity [Pa s] of fresh water at T [deg C].

    Density: Tanaka et al. (2001, Metrologia 38) fit, accurate to ~1e-3 kg/m^3
    on 0-40 C. Viscosity: Vogel equation mu = A exp(B / (T - C)) with
    A = 2.939e-5 Pa s, B = 507.88 K, C = 149.3 K (within ~1 % on 0-100 C).
    At 20 C: rho_f = 998.21 kg/m^3, mu = 1.0035e-3 Pa s (nu = 1.005e-6 m^2/s).
    """
    if not math.isfinite(temperature_c) or not -5.0 <= temperature_c <= 100.0:
        raise ValueError(f"temperature_c must be within -5..100 deg C, got {temperature_c}")
    t = temperature_c
    a1, a2, a3, a4, a5 = -3.983035, 301.797, 522528.9, 69.34881, 999.974950
    rho = a5 * (1.0 - (t + a1) ** 2 * (t + a2) / (a3 * (t + a4)))
    kelvin = t + 273.15
    mu = 2.939e-5 * math.exp(507.88 / (kelvin - 149.3))
    return {"rho_f": rho, "mu": mu, "nu": mu / rho}


def flow_scales(G, rho_f, mu) -> dict:
    """Length, velocity and time scales of the cellular flow for shear rate G.

    G [1/s], rho_f [kg/m^3], mu [Pa s] -> L [m] (Kolmogorov length),
    U0 [m/s] = G L / 4, T [s] = L / U0 = 4 / G.
    """
    G = _positive("G", G)
    rho_f = _positive("rho_f", rho_f)
    mu = _positive("mu", mu)
    L = np.sqrt(mu / (rho_f * G))
    U0 = G * L / 4.0
    return {"L": _out(L), "U0": _out(U0), "T": _out(L / U0)}


def concentration_to_phi(c, rho_p, mapping: CToPhi = "volume"):
    """Mass concentration c [kg/m^3] -> pseudo volume fraction phi (module docstring)."""
    c = _positive("c", c)
    rho_p = _positive("rho_p", rho_p)
    phi_v = c / rho_p
    if mapping == "volume":
        phi = phi_v
    elif mapping == "spacing":
        phi = (math.pi / 6.0) ** (1.0 / 3.0) * phi_v ** (2.0 / 3.0)
    else:
        raise ValueError(f"c_to_phi must be 'volume' or 'spacing', got {mapping!r}")
    if np.any(phi >= 1):
        raise ValueError(f"c={c!r} kg/m^3 gives phi >= 1: c is in kg/m^3 (50 mg/l = 0.05)")
    return _out(phi)


def phi_to_concentration(phi, rho_p, mapping: CToPhi = "volume"):
    """Inverse of :func:`concentration_to_phi`: phi -> c [kg/m^3]."""
    phi = _positive("phi", phi)
    rho_p = _positive("rho_p", rho_p)
    if mapping == "volume":
        phi_v = phi
    elif mapping == "spacing":
        phi_v = (phi / (math.pi / 6.0) ** (1.0 / 3.0)) ** 1.5
    else:
        raise ValueError(f"c_to_phi must be 'volume' or 'spacing', got {mapping!r}")
    return _out(phi_v * rho_p)


def settling_velocity(D_p, rho_p, rho_f, mu, g: float = GRAVITY):
    """Stokes settling velocity v_s = (rho_p - rho_f) g D_p^2 / (18 mu) [m/s].

    Negative (rising) when rho_p < rho_f; the model's W must be >= 0, which
    :func:`to_dimensionless` checks.
    """
    D_p = _positive("D_p", D_p)
    rho_p = _positive("rho_p", rho_p)
    rho_f = _positive("rho_f", rho_f)
    mu = _positive("mu", mu)
    return _out((rho_p - rho_f) * g * D_p**2 / (18.0 * mu))


def to_dimensionless(
    *,
    G,
    rho_f,
    mu,
    D_p,
    rho_p,
    A_H,
    c,
    W=None,
    g: float = GRAVITY,
    c_to_phi: CToPhi = "volume",
) -> dict:
    """Physical inputs -> the model's dimensionless inputs.

    Parameters (SI units; arrays broadcast):
      G [1/s] shear rate, rho_f [kg/m^3], mu [Pa s] (dynamic viscosity),
      D_p [m] primary particle diameter, rho_p [kg/m^3] particle density,
      A_H [J] Hamaker constant, c [kg/m^3] mass concentration (= g/l),
      W: dimensionless settling velocity; None derives it from Stokes' law
      with gravity g [m/s^2] (W = v_s / U0).
    Returns a dict with St, Co, D, phi, rho_s, W and the scales L [m],
    U0 [m/s], T [s] (t = t_phys / T).
    """
    numbers = (G, rho_f, mu, D_p, rho_p, A_H, c, g) + (() if W is None else (W,))
    if all(type(x) is float for x in numbers):  # one prediction: see _to_dimensionless_floats
        out = _to_dimensionless_floats(G, rho_f, mu, D_p, rho_p, A_H, c, W, g, c_to_phi)
        if out is not None:
            return out
    scales = flow_scales(G, rho_f, mu)
    L, U0 = np.asarray(scales["L"]), np.asarray(scales["U0"])
    D_p = _positive("D_p", D_p)
    rho_p = _positive("rho_p", rho_p)
    A_H = _positive("A_H", A_H)
    rho_f_a = np.asarray(rho_f, dtype=float)
    mu_a = np.asarray(mu, dtype=float)
    D = D_p / L
    rho_s = rho_p / rho_f_a
    St = U0 * rho_p * D_p**2 / (18.0 * L * mu_a)
    Co = A_H / (CO_FACTOR * D_p) / (rho_f_a * U0**2 * L**2)
    if W is None:
        W_arr = np.asarray(settling_velocity(D_p, rho_p, rho_f_a, mu_a, g)) / U0
        if np.any(W_arr < 0):
            raise ValueError(
                "W: particles lighter than the fluid (rho_p < rho_f) rise; the model needs "
                "W >= 0 (give W explicitly, e.g. W=0)"
            )
    else:
        W_arr = _positive("W", W, allow_zero=True)
    phi = np.asarray(concentration_to_phi(c, rho_p, c_to_phi))
    return {
        "St": _out(St),
        "Co": _out(Co),
        "D": _out(D),
        "phi": _out(phi),
        "rho_s": _out(rho_s),
        "W": _out(W_arr),
        "L": _out(L),
        "U0": _out(U0),
        "T": _out(L / U0),
    }


def _to_dimensionless_floats(G, rho_f, mu, D_p, rho_p, A_H, c, W, g, c_to_phi) -> dict | None:
    """:func:`to_dimensionless` of plain floats, in plain floats.

    A synchronous prediction converts one set of numbers: through numpy,
    each of the dozen operations on a 0-d array costs more than in plain floats
    (docs/service-internals.md, "Performance": predict). The operations here are those of the array path in
    the same order, each an IEEE-754 double operation rounded the same way
    (``x * x`` for numpy's ``x**2``, which numpy computes as a square;
    ``math.sqrt`` and numpy's sqrt are both correctly rounded), so the results
    are bitwise the array path's (``tests/engine/calibration/test_units.py`` compares
    them). Returns None for anything the array path would refuse, or the
    ``spacing`` mapping (a power through libm): the array path then raises its
    error, or computes.
    """
    if c_to_phi != "volume":
        return None
    for x in (G, rho_f, mu, D_p, rho_p, A_H, c):
        if not (math.isfinite(x) and x > 0):
            return None
    if W is not None and not (math.isfinite(W) and W >= 0):
        return None
    try:
        L = math.sqrt(mu / (rho_f * G))
        U0 = G * L / 4.0
        D = D_p / L
        rho_s = rho_p / rho_f
        St = U0 * rho_p * (D_p * D_p) / (18.0 * L * mu)
        Co = A_H / (CO_FACTOR * D_p) / (rho_f * (U0 * U0) * (L * L))
        if W is None:
            W = (rho_p - rho_f) * g * (D_p * D_p) / (18.0 * mu) / U0
    except ZeroDivisionError:  # a denominator underflowed to 0: numpy's inf, its warning
        return None
    if W < 0:
        return None
    phi = c / rho_p
    if phi >= 1:
        return None
    return {
        "St": St,
        "Co": Co,
        "D": D,
        "phi": phi,
        "rho_s": rho_s,
        "W": W,
        "L": L,
        "U0": U0,
        "T": L / U0,
    }


def to_physical(
    *,
    D,
    rho_s,
    Co,
    phi,
    G,
    rho_f,
    mu,
    W=None,
    c_to_phi: CToPhi = "volume",
) -> dict:
    """Dimensionless inputs + the flow (G [1/s], rho_f [kg/m^3], mu [Pa s]) -> physical.

    Returns D_p [m], rho_p [kg/m^3], A_H [J], c [kg/m^3], St (implied:
    rho_s D^2 / 72, St cannot be chosen independently in physical units) and,
    when W is given, the settling velocity v_s = W U0 [m/s].
    """
    scales = flow_scales(G, rho_f, mu)
    L, U0 = np.asarray(scales["L"]), np.asarray(scales["U0"])
    D = _positive("D", D)
    rho_s = _positive("rho_s", rho_s)
    Co = _positive("Co", Co)
    rho_f_a = np.asarray(rho_f, dtype=float)
    D_p = D * L
    rho_p = rho_s * rho_f_a
    A_H = Co * CO_FACTOR * D_p * rho_f_a * U0**2 * L**2
    out = {
        "D_p": _out(D_p),
        "rho_p": _out(rho_p),
        "A_H": _out(A_H),
        "c": phi_to_concentration(phi, rho_p, c_to_phi),
        "St": _out(rho_s * D**2 / 72.0),
        "L": _out(L),
        "U0": _out(U0),
        "T": _out(L / U0),
    }
    if W is not None:
        out["v_s"] = _out(_positive("W", W, allow_zero=True) * U0)
    return out
