"""The law itself and its evaluation: N_max, b, Nbar(t) and D_f, vectorised.

docs/model.md §9 (the equations are in :mod:`floclab.engine.laws`). A law is a
:class:`FittedLaw` (pydantic, JSON round trip); the paper's is
:func:`paper_law`. Every function broadcasts its numpy inputs together.

Decisions (documented in docs/analysis.md too):

* N_max is floored at 1 (a floc holds at least one particle) and, when the
  number of particles N of a simulation is given, capped at N. In physical
  units there is no N (the suspension is unbounded), so no cap is applied
  unless ``N`` is passed.
* N_int defaults to 1 (all primary particles at t = 0), i.e. N_f,int = N.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from floclab.engine.calibration import units
from floclab.engine.dem.scene import TABLE1_RANGES
from floclab.engine.laws.power_law import INPUTS, PowerLaw
from floclab.engine.laws.surrogate import Surrogate
from pydantic import BaseModel, ConfigDict, Field

#: the paper's St split between the two branches of b
ST_SWITCH = 0.7


class FittedLaw(BaseModel):
    """A flocculation law: N_max and the two branches of b, with its provenance."""

    model_config = ConfigDict(extra="forbid")

    id: str = "paper"
    description: str = ""
    st_switch: float = Field(ST_SWITCH, gt=0)
    n_max: PowerLaw
    b_low: PowerLaw = Field(description="|b| for St <= st_switch")
    b_high: PowerLaw = Field(description="|b| for St > st_switch")
    cap_softness: float | None = Field(
        None,
        gt=0,
        description="p of the box's soft bounds: N_max in a box of N particles is "
        "((N_max^-p + N^-p)^(-1/p))^p + 1)^(1/p); None: the hard bounds min(max(N_max, 1), N)",
    )
    surrogate: Surrogate | None = Field(
        None,
        description="floclab's law: the Gaussian-process surrogate that answers inside the "
        "campaign's design (engine.laws.surrogate.Surrogate); None: the power laws answer",
    )
    deviation: dict | None = Field(None, description="fitting deviation on the runs")
    n_records: int | None = None
    excluded: list[dict] = Field(default_factory=list)
    notes: list[str] = Field(default_factory=list)


def paper_law() -> FittedLaw:
    """The law of Zhao et al. (2020), eqs. 3.2-3.5 (a1 = a2 = 1 for cellular flow)."""

    def pl(pref, *exps):
        return PowerLaw(prefactor=pref, exponents=dict(zip(INPUTS, exps)), source="paper")

    return FittedLaw(
        id="paper",
        description="Zhao et al. (2020, JFM) eqs. 3.2-3.5; about +-30 % over 300 runs",
        n_max=pl(8.5, 0.65, 0.58, -2.9, 0.39, -0.49, -0.38),
        b_low=pl(0.7, 0.36, -0.017, -0.36, 0.75, -0.11, -1.4),
        b_high=pl(0.3, -0.38, 0.0022, -0.61, 0.67, 0.033, -0.46),
    )


def log_inputs(St, Co, D, phi, rho_s, W) -> dict[str, np.ndarray]:
    """ln of each input (W as W + 1), validated; arrays broadcast."""
    raw = {"St": St, "Co": Co, "D": D, "phi": phi, "rho_s": rho_s}
    logs = {}
    for name, value in raw.items():
        arr = np.asarray(value, dtype=float)
        # a scalar (the usual case) is tested as a float: np.all on a 0-d array
        # costs more than the rest of its evaluation (`floclab bench calls`)
        ok = (
            (math.isfinite(float(arr)) and float(arr) > 0)
            if arr.ndim == 0
            else (np.all(np.isfinite(arr)) and np.all(arr > 0))
        )
        if not ok:
            raise ValueError(f"{name} must be finite and positive")
        logs[name] = np.log(arr)
    w = np.asarray(W, dtype=float)
    ok = (
        (math.isfinite(float(w)) and float(w) >= 0)
        if w.ndim == 0
        else (np.all(np.isfinite(w)) and np.all(w >= 0))
    )
    if not ok:
        raise ValueError("W must be finite and non-negative")
    logs["W1"] = np.log1p(w)
    return logs


@functools.lru_cache(maxsize=1)
def shared_paper_law() -> FittedLaw:
    """One paper's law for the evaluations that only read it (here and in
    laws.prediction): building it validates four models, a real share of a
    prediction's cost (`floclab bench laws`)."""
    return paper_law()


def _law(law: FittedLaw | None) -> FittedLaw:
    return shared_paper_law() if law is None else law


def n_max(
    St,
    Co,
    D,
    phi,
    rho_s,
    W=0.0,
    *,
    N=None,
    a1=1.0,
    law: FittedLaw | None = None,
    floor: bool = True,
):
    """Equilibrium mean particles per floc N_max (dimensionless inputs; arrays).

    Floored at 1 (unless ``floor=False``: the bare power law) and, when N
    (particles in the simulation) is given, capped at N.
    """
    return n_max_logs(log_inputs(St, Co, D, phi, rho_s, W), N, a1, _law(law), floor)


def b_coefficient(St, Co, D, phi, rho_s, W=0.0, *, a2=1.0, law: FittedLaw | None = None):
    """Aggregation rate b (< 0, per unit model time L/U0) with the St switch.

    Branch b_low applies for St <= law.st_switch, b_high above.
    """
    return b_logs(log_inputs(St, Co, D, phi, rho_s, W), St, a2, _law(law))


def n_max_logs(logs, N, a1, law: FittedLaw, floor: bool = True):
    """N_max from the inputs' logs (:func:`log_inputs`), so callers evaluating
    several quantities at one point take the logs once."""
    if not a1 > 0:
        raise ValueError(f"a1 must be positive, got {a1}")
    if law.surrogate is not None:  # floclab's law: the surrogate in range, its rule outside
        log_value = law.surrogate.log_n_max(logs) + math.log(a1)
    else:
        log_value = law.n_max.log_value(logs) + math.log(a1)
    if law.cap_softness is not None:  # floclab's law: the box's bounds approached softly
        p = law.cap_softness
        if N is not None:
            log_value = -np.logaddexp(-p * log_value, -p * np.log(np.asarray(N, dtype=float))) / p
        if floor:
            log_value = np.logaddexp(p * log_value, 0.0) / p
        return np.exp(log_value)
    value = np.exp(log_value)
    if N is not None:
        value = np.minimum(value, np.asarray(N, dtype=float))
    return np.maximum(value, 1.0) if floor else value


def b_logs(logs, St, a2, law: FittedLaw):
    """b from the inputs' logs (:func:`log_inputs`); St picks the law's branch."""
    if not a2 > 0:
        raise ValueError(f"a2 must be positive, got {a2}")
    if law.surrogate is not None and law.surrogate.b is not None:
        return -a2 * np.exp(law.surrogate.log_b(logs))
    low = law.b_low.log_value(logs)
    high = law.b_high.log_value(logs)
    return -a2 * np.exp(np.where(np.asarray(St, dtype=float) <= law.st_switch, low, high))


def nbar(t, n_max_value, b, n_int=1.0):
    """Mean particles per floc Nbar(t) (eq. 3.2); t in model units, arrays broadcast."""
    t = np.asarray(t, dtype=float)
    inv_max = 1.0 / np.asarray(n_max_value, dtype=float)
    inv_int = 1.0 / np.asarray(n_int, dtype=float)
    return 1.0 / ((inv_int - inv_max) * np.exp(np.asarray(b) * t) + inv_max)


def floc_diameter(nbar_value, D_p, n_f):
    """Mean floc size D_f = Nbar^(1/n_f) D_p (same unit as D_p)."""
    if not 1.0 <= n_f <= 3.0:
        raise ValueError(f"n_f (fractal dimension) must be within 1..3, got {n_f}")
    return np.asarray(nbar_value, dtype=float) ** (1.0 / n_f) * np.asarray(D_p, dtype=float)


def predict_physical_arrays(
    *,
    G,
    rho_f,
    mu,
    D_p,
    rho_p,
    A_H,
    c,
    n_f=2.0,
    W=None,
    t_s=None,
    a1=1.0,
    a2=1.0,
    law: FittedLaw | None = None,
    c_to_phi: units.CToPhi = "volume",
) -> dict[str, np.ndarray]:
    """The law for many physical points at once (one time per point, or none).

    Inputs in SI (see :func:`floclab.engine.calibration.units.to_dimensionless`), arrays
    broadcast. Returns N_max, b [model units], b_per_s [1/s], D_f_eq_um [um]
    and, when ``t_s`` [s] is given, Nbar and D_f_um at that time (from N_int = 1).
    """
    dim = units.to_dimensionless(
        G=G, rho_f=rho_f, mu=mu, D_p=D_p, rho_p=rho_p, A_H=A_H, c=c, W=W, c_to_phi=c_to_phi
    )
    law = _law(law)
    logs = log_inputs(dim["St"], dim["Co"], dim["D"], dim["phi"], dim["rho_s"], dim["W"])
    nmax = n_max_logs(logs, None, a1, law)
    b = b_logs(logs, dim["St"], a2, law)
    d_um = np.asarray(D_p, dtype=float) * 1e6
    out = {
        "N_max": nmax,
        "b": b,
        "b_per_s": b / np.asarray(dim["T"]),
        "D_f_eq_um": floc_diameter(nmax, d_um, n_f),
    }
    if t_s is not None:
        nb = nbar(np.asarray(t_s, dtype=float) / np.asarray(dim["T"]), nmax, b)
        out["Nbar"] = nb
        out["D_f_um"] = floc_diameter(nb, d_um, n_f)
    return out


def table1_warnings(values: dict[str, float]) -> list[str]:
    """Messages for each input outside the campaign's range (the paper's Table 1).

    The laws were fitted on runs inside these ranges (the paper's 300 runs,
    floclab's campaign): outside them a prediction is an extrapolation.
    """
    msgs = []
    for key, (lo, hi) in TABLE1_RANGES.items():
        if key in values and not lo <= values[key] <= hi:
            msgs.append(
                f"{key}={values[key]:.4g} is outside the campaign's range {lo}-{hi} "
                "(the paper's Table 1): the law is extrapolated"
            )
    return msgs
