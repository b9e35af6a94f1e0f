"""The fitted flocculation law of Zhao et al. (2020), its refits, and predictions.

docs/model.md §9. Mean number of particles per floc (dimensionless time t):

    Nbar(t) = 1 / ((1/N_int - 1/N_max) e^(b t) + 1/N_max)
    N_max   = a1 A  St^e1 Co^e2 D^e3 phi^e4 rho_s^e5 (W+1)^e6     (capped at N)
    b       = -a2 B St^f1 Co^f2 D^f3 phi^f4 rho_s^f5 (W+1)^f6     (two branches,
                                                                  split at St = 0.7)
    D_f     = Nbar^(1/n_f) D_p

Everything here is vectorised over numpy arrays (inputs broadcast together).
A law is a :class:`FittedLaw` (pydantic, JSON round trip): the paper's is
:func:`paper_law`; :func:`refit_law` fits the same functional form to
floclab's own runs.

Decisions (documented in docs/analysis.md too):

* N_max is floored at 1 (a floc holds at least one particle) and, when the
  number of particles N of a simulation is given, capped at N. In physical
  units there is no N (the suspension is unbounded), so no cap is applied
  unless ``N`` is passed.
* N_int defaults to 1 (all primary particles at t = 0), i.e. N_f,int = N.
* Refits exclude, with the reason listed in ``FittedLaw.excluded``:
  runs with n_f_min >= N (no aggregation: N_max = 1 is the floor, a
  censored value, and b is meaningless) from both fits; runs with
  n_f_min <= 1 (everything in one floc: N_max = N is the cap, censored)
  from the N_max fit; runs with b == 0 (no measurable decay) from the b fit.
  An input that takes one value over all kept runs cannot determine its
  exponent: it is held at the paper's value and listed in ``fixed``.
  A b branch (St <= 0.7 or St > 0.7) with too few runs to fit keeps the
  paper's branch (``source='paper'``) and says so in ``notes``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from . import units
from .scene import TABLE1_RANGES

#: regressors of every power law, in order; "W1" stands for (W + 1)
INPUTS = ("St", "Co", "D", "phi", "rho_s", "W1")
#: the paper's St split between the two branches of b
ST_SWITCH = 0.7
#: fitting-deviation band of the paper (+-30 %)
DEVIATION_BAND = 0.3


class PowerLaw(BaseModel):
    """value = prefactor * prod(x_k^exponent_k); sign applied by the caller.

    ``prefactor`` > 0 is the magnitude (b's minus sign is in the law).
    Confidence intervals are 95 % bootstrap percentiles (refits only),
    standard errors are those of ordinary least squares in log space.
    """

    model_config = ConfigDict(extra="forbid")

    prefactor: float = Field(gt=0)
    exponents: dict[str, float]
    prefactor_ci: list[float] | None = None
    exponents_ci: dict[str, list[float]] | None = None
    exponents_se: dict[str, float] | None = None
    fixed: list[str] = Field(default_factory=list, description="exponents held, not fitted")
    source: Literal["paper", "refit"] = "paper"
    n_runs: int | None = None
    rms_log: float | None = Field(None, description="rms residual of ln(value)")

    @model_validator(mode="after")
    def _keys(self) -> PowerLaw:
        if set(self.exponents) != set(INPUTS):
            raise ValueError(f"exponents must have exactly the keys {INPUTS}")
        return self

    def log_value(self, logs: dict[str, np.ndarray]) -> np.ndarray:
        """ln(value) for the dict of ln-inputs ``logs`` (keys INPUTS)."""
        out = math.log(self.prefactor)
        for key in INPUTS:
            e = self.exponents[key]
            if e != 0.0:
                out = out + e * logs[key]
        return np.asarray(out, dtype=float)


class FittedLaw(BaseModel):
    """A flocculation law: N_max and the two branches of b, with its provenance."""

    model_config = ConfigDict(extra="forbid")

    id: str = "paper"
    description: str = ""
    st_switch: float = Field(ST_SWITCH, gt=0)
    n_max: PowerLaw
    b_low: PowerLaw = Field(description="|b| for St <= st_switch")
    b_high: PowerLaw = Field(description="|b| for St > st_switch")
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


# ------------------------------------------------------------------ evaluation
def _log_inputs(St, Co, D, phi, rho_s, W) -> dict[str, np.ndarray]:
    """ln of each input (W as W + 1), validated; arrays broadcast."""
    raw = {"St": St, "Co": Co, "D": D, "phi": phi, "rho_s": rho_s}
    logs = {}
    for name, value in raw.items():
        arr = np.asarray(value, dtype=float)
        if not (np.all(np.isfinite(arr)) and np.all(arr > 0)):
            raise ValueError(f"{name} must be finite and positive")
        logs[name] = np.log(arr)
    w = np.asarray(W, dtype=float)
    if not (np.all(np.isfinite(w)) and np.all(w >= 0)):
        raise ValueError("W must be finite and non-negative")
    logs["W1"] = np.log1p(w)
    return logs


def _law(law: FittedLaw | None) -> FittedLaw:
    return paper_law() if law is None else law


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
    return _n_max_logs(_log_inputs(St, Co, D, phi, rho_s, W), N, a1, _law(law), floor)


def b_coefficient(St, Co, D, phi, rho_s, W=0.0, *, a2=1.0, law: FittedLaw | None = None):
    """Aggregation rate b (< 0, per unit model time L/U0) with the St switch.

    Branch b_low applies for St <= law.st_switch, b_high above.
    """
    return _b_logs(_log_inputs(St, Co, D, phi, rho_s, W), St, a2, _law(law))


def _n_max_logs(logs, N, a1, law: FittedLaw, floor: bool = True):
    if not a1 > 0:
        raise ValueError(f"a1 must be positive, got {a1}")
    value = np.exp(law.n_max.log_value(logs) + math.log(a1))
    if N is not None:
        value = np.minimum(value, np.asarray(N, dtype=float))
    return np.maximum(value, 1.0) if floor else value


def _b_logs(logs, St, a2, law: FittedLaw):
    if not a2 > 0:
        raise ValueError(f"a2 must be positive, got {a2}")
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

    Inputs in SI (see :func:`floclab.engine.units.to_dimensionless`), arrays
    broadcast. Returns N_max, b [model units], b_per_s [1/s], D_f_eq_um [um]
    and, when ``t_s`` [s] is given, Nbar and D_f_um at that time (from N_int = 1).
    """
    dim = units.to_dimensionless(
        G=G, rho_f=rho_f, mu=mu, D_p=D_p, rho_p=rho_p, A_H=A_H, c=c, W=W, c_to_phi=c_to_phi
    )
    law = _law(law)
    logs = _log_inputs(dim["St"], dim["Co"], dim["D"], dim["phi"], dim["rho_s"], dim["W"])
    nmax = _n_max_logs(logs, None, a1, law)
    b = _b_logs(logs, dim["St"], a2, law)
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
    """Messages for each input outside the paper's Table 1 range (extrapolation)."""
    msgs = []
    for key, (lo, hi) in TABLE1_RANGES.items():
        if key in values and not lo <= values[key] <= hi:
            msgs.append(
                f"{key}={values[key]:.4g} is outside the paper's range {lo}-{hi}: "
                "the law is extrapolated"
            )
    return msgs


# --------------------------------------------------------------------- refits
RECORD_KEYS = ("St", "Co", "D", "phi", "rho_s", "W", "N", "n_f_min", "b")


def records_to_columns(records: Sequence[dict]) -> dict[str, np.ndarray]:
    if len(records) == 0:
        raise ValueError("records: no runs given")
    cols = {k: np.empty(len(records)) for k in RECORD_KEYS}
    for i, rec in enumerate(records):
        for k in RECORD_KEYS:
            if k not in rec or rec[k] is None:
                raise ValueError(f"records[{i}].{k} is missing")
            v = float(rec[k])
            if not math.isfinite(v):
                raise ValueError(f"records[{i}].{k} must be finite, got {v}")
            cols[k][i] = v
        for k in ("St", "Co", "D", "phi", "rho_s", "N", "n_f_min"):
            if cols[k][i] <= 0:
                raise ValueError(f"records[{i}].{k} must be positive, got {cols[k][i]}")
        if cols["W"][i] < 0:
            raise ValueError(f"records[{i}].W must be non-negative, got {cols['W'][i]}")
        if cols["b"][i] > 0:
            raise ValueError(f"records[{i}].b must be <= 0 (a decay rate), got {cols['b'][i]}")
    return cols


def _design(cols, idx) -> dict[str, np.ndarray]:
    return {
        "St": np.log(cols["St"][idx]),
        "Co": np.log(cols["Co"][idx]),
        "D": np.log(cols["D"][idx]),
        "phi": np.log(cols["phi"][idx]),
        "rho_s": np.log(cols["rho_s"][idx]),
        "W1": np.log1p(cols["W"][idx]),
    }


def _ols(X: np.ndarray, y: np.ndarray):
    """Least squares y ~ X; returns (coef, se, rms) or None when rank deficient."""
    coef, _, rank, _ = np.linalg.lstsq(X, y, rcond=None)
    if rank < X.shape[1]:
        return None
    resid = y - X @ coef
    dof = X.shape[0] - X.shape[1]
    rms = float(np.sqrt(np.mean(resid**2)))
    if dof > 0:
        s2 = float(resid @ resid) / dof
        cov = s2 * np.linalg.inv(X.T @ X)
        se = np.sqrt(np.clip(np.diag(cov), 0, None))
    else:
        se = np.full(X.shape[1], np.nan)
    return coef, se, rms


def _fit_power_law(logs, y, base: PowerLaw, n_boot: int, rng) -> PowerLaw:
    """ln(value) = ln A + sum e_k ln x_k by least squares; bootstrap over rows."""
    n = y.shape[0]
    free = [k for k in INPUTS if np.ptp(logs[k]) > 1e-12]
    fixed = [k for k in INPUTS if k not in free]
    offset = np.zeros(n)
    for k in fixed:
        offset = offset + base.exponents[k] * logs[k]
    X = np.column_stack([np.ones(n)] + [logs[k] for k in free])
    if n < X.shape[1] + 1:
        raise ValueError(
            f"{n} runs cannot determine {X.shape[1]} coefficients (prefactor and exponents "
            f"of {free}): at least {X.shape[1] + 1} runs needed"
        )
    target = y - offset
    fit = _ols(X, target)
    if fit is None:
        raise ValueError(f"the runs do not separate the exponents of {free} (collinear inputs)")
    coef, se, rms = fit
    boots = []
    for _ in range(n_boot):
        idx = rng.integers(0, n, n)
        bf = _ols(X[idx], target[idx])
        if bf is not None:
            boots.append(bf[0])
    exps = {k: float(base.exponents[k]) for k in fixed}
    exps.update({k: float(c) for k, c in zip(free, coef[1:])})
    se_d = {k: 0.0 for k in fixed}
    se_d.update({k: float(s) for k, s in zip(free, se[1:])})
    pref_ci, exp_ci = None, None
    if len(boots) >= 10:
        B = np.array(boots)
        lo, hi = np.percentile(B, [2.5, 97.5], axis=0)
        pref_ci = [float(np.exp(lo[0])), float(np.exp(hi[0]))]
        exp_ci = {k: [exps[k], exps[k]] for k in fixed}
        exp_ci.update({k: [float(lo[j + 1]), float(hi[j + 1])] for j, k in enumerate(free)})
    return PowerLaw(
        prefactor=float(np.exp(coef[0])),
        exponents={k: exps[k] for k in INPUTS},
        prefactor_ci=pref_ci,
        exponents_ci=exp_ci,
        exponents_se={k: se_d[k] for k in INPUTS},
        fixed=fixed,
        source="refit",
        n_runs=int(n),
        rms_log=rms,
    )


def law_deviation(law: FittedLaw, records: Sequence[dict], *, n_worst: int = 5) -> dict:
    """Fitting deviation of ``law`` on runs: share of predictions within +-30 %.

    For each kept run (exclusions as in :func:`refit_law`) the ratio
    predicted/simulated of N_max and of b; returns, per quantity, the number
    of runs, the share with |ratio - 1| <= 0.3, the median |ratio - 1|, and
    the ``n_worst`` runs with the largest |ln ratio| (index, simulated,
    predicted, ratio).
    """
    cols = records_to_columns(records)
    keep_n, keep_b, _ = exclusion_masks(cols)
    out = {}
    sims = {"N_max": cols["N"] / cols["n_f_min"], "b": cols["b"]}
    pred_n = n_max(
        cols["St"],
        cols["Co"],
        cols["D"],
        cols["phi"],
        cols["rho_s"],
        cols["W"],
        N=cols["N"],
        law=law,
    )
    pred_b = b_coefficient(
        cols["St"], cols["Co"], cols["D"], cols["phi"], cols["rho_s"], cols["W"], law=law
    )
    for name, keep, pred in (("N_max", keep_n, pred_n), ("b", keep_b, pred_b)):
        idx = np.flatnonzero(keep)
        if idx.size == 0:
            out[name] = {"n_runs": 0, "share_within_30pct": None, "worst": []}
            continue
        ratio = pred[idx] / sims[name][idx]
        err = np.abs(np.log(ratio))
        order = np.argsort(-err)[:n_worst]
        out[name] = {
            "n_runs": int(idx.size),
            "share_within_30pct": float(np.mean(np.abs(ratio - 1.0) <= DEVIATION_BAND)),
            "median_abs_deviation": float(np.median(np.abs(ratio - 1.0))),
            "worst": [
                {
                    "index": int(idx[j]),
                    "simulated": float(sims[name][idx[j]]),
                    "predicted": float(pred[idx[j]]),
                    "ratio": float(ratio[j]),
                }
                for j in order
            ],
        }
    return out


def exclusion_masks(cols):
    """Masks of runs kept for the N_max and b fits, and the exclusion list."""
    N, nmin, b = cols["N"], cols["n_f_min"], cols["b"]
    no_agg = nmin >= N
    capped = nmin <= 1.0
    zero_b = b == 0.0
    keep_n = ~no_agg & ~capped
    keep_b = ~no_agg & ~zero_b
    excluded = []
    for i in range(N.shape[0]):
        if no_agg[i]:
            excluded.append(
                {
                    "index": i,
                    "fits": ["N_max", "b"],
                    "reason": "n_f_min >= N: no aggregation (N_max = 1 is censored)",
                }
            )
            continue
        if capped[i]:
            excluded.append(
                {
                    "index": i,
                    "fits": ["N_max"],
                    "reason": "n_f_min <= 1: one floc, N_max = N is censored by the cap",
                }
            )
        if zero_b[i]:
            excluded.append({"index": i, "fits": ["b"], "reason": "b == 0: no measurable decay"})
    return keep_n, keep_b, excluded


def refit_law(
    records: Sequence[dict],
    *,
    n_boot: int = 200,
    seed: int = 0,
    st_switch: float = ST_SWITCH,
    law_id: str = "refit",
    description: str = "",
) -> FittedLaw:
    """Refit the paper's functional form to finished runs.

    ``records``: one dict per run with St, Co, D, phi, rho_s, W, N (particles),
    n_f_min and b (from :func:`floclab.engine.analysis.fit_nf`). N_max = N /
    n_f_min and |b| are fitted as power laws by least squares in log space;
    b separately for St <= st_switch and St > st_switch. 95 % confidence
    intervals come from ``n_boot`` bootstrap resamples of the runs (seeded by
    ``seed``, reproducible). The fitting deviation (share within +-30 %, worst
    cases) is computed on the kept runs. Exclusions and held exponents: see
    the module docstring. Raises ValueError naming the record and field for
    bad input, or when too few runs remain.
    """
    if n_boot < 0:
        raise ValueError(f"n_boot must be >= 0, got {n_boot}")
    cols = records_to_columns(records)
    keep_n, keep_b, excluded = exclusion_masks(cols)
    base = paper_law()
    rng = np.random.default_rng(seed)
    notes = []
    idx_n = np.flatnonzero(keep_n)
    if idx_n.size == 0:
        raise ValueError("records: no run is usable for the N_max fit (see exclusions)")
    y_n = np.log(cols["N"][idx_n] / cols["n_f_min"][idx_n])
    law_n = _fit_power_law(_design(cols, idx_n), y_n, base.n_max, n_boot, rng)
    branches = {}
    for name, mask in (("b_low", cols["St"] <= st_switch), ("b_high", cols["St"] > st_switch)):
        idx = np.flatnonzero(keep_b & mask)
        try:
            if idx.size == 0:
                raise ValueError("no usable runs")
            y = np.log(-cols["b"][idx])
            branches[name] = _fit_power_law(_design(cols, idx), y, getattr(base, name), n_boot, rng)
        except ValueError as err:
            branches[name] = getattr(base, name)
            notes.append(f"{name} kept at the paper's branch ({idx.size} usable runs: {err})")
    law = FittedLaw(
        id=law_id,
        description=description or f"refit on {len(records)} runs",
        st_switch=st_switch,
        n_max=law_n,
        b_low=branches["b_low"],
        b_high=branches["b_high"],
        n_records=len(records),
        excluded=excluded,
        notes=notes,
    )
    law.deviation = law_deviation(law, records)
    return law


# ----------------------------------------------------------------- prediction
class PhysicalInputs(BaseModel):
    """A suspension in SI units (water at 20 C by default)."""

    model_config = ConfigDict(extra="forbid")

    G: float = Field(gt=0, le=1e5, description="turbulent shear rate G [1/s]")
    rho_f: float = Field(998.2, gt=0, description="fluid density [kg/m^3]")
    mu: float = Field(1.0e-3, gt=0, lt=10, description="dynamic viscosity [Pa s]")
    D_p: float = Field(gt=0, lt=1e-3, description="primary particle diameter [m] (5 um = 5e-6)")
    rho_p: float = Field(2650.0, gt=0, description="particle density [kg/m^3]")
    A_H: float = Field(1e-20, gt=0, lt=1e-17, description="Hamaker constant [J]")
    c: float = Field(gt=0, lt=100, description="mass concentration [kg/m^3] (50 mg/l = 0.05)")
    W: float | None = Field(
        None, ge=0, description="dimensionless settling velocity; default: Stokes v_s / U0"
    )
    g: float = Field(units.GRAVITY, ge=0, description="gravity [m/s^2]")


class DimensionlessInputs(BaseModel):
    """The model's inputs directly (docs/model.md §1.2)."""

    model_config = ConfigDict(extra="forbid")

    St: float = Field(gt=0, description="Stokes number")
    Co: float = Field(gt=0, description="cohesive number")
    D: float = Field(gt=0, lt=1, description="primary particle diameter in L")
    phi: float = Field(gt=0, lt=1, description="pseudo volume fraction")
    rho_s: float = Field(gt=0, description="density ratio")
    W: float = Field(0.0, ge=0, description="settling velocity v_s / U0")
    N: float | None = Field(None, ge=1, description="particles in the box: caps N_max")


class PredictRequest(BaseModel):
    """Input of ``predict``: a suspension (physical or dimensionless) and a law.

    Times ``t`` are seconds for physical inputs and model time L/U0 for
    dimensionless ones; without ``t`` a grid of ``n_t`` points from 0 to the
    time at which 1/Nbar is within 1 % of 1/N_max is used.
    """

    model_config = ConfigDict(extra="forbid")

    physical: PhysicalInputs | None = None
    dimensionless: DimensionlessInputs | None = None
    n_f: float = Field(2.0, ge=1, le=3, description="fractal dimension of the flocs")
    t: list[float] | None = Field(None, description="output times (s, or model units)")
    n_t: int = Field(101, ge=2, le=100_000, description="points of the default time grid")
    law: str = Field("paper", description="law id ('paper' or a stored fitted law)")
    a1: float = Field(1.0, gt=0, description="N_max calibration factor")
    a2: float = Field(1.0, gt=0, description="b calibration factor")
    D_0: float | None = Field(
        None, gt=0, description="initial mean floc size (m, or units of L); default D_p"
    )
    c_to_phi: Literal["volume", "spacing"] = Field("volume", description="c -> phi mapping")

    @model_validator(mode="after")
    def _one_kind(self) -> PredictRequest:
        if (self.physical is None) == (self.dimensionless is None):
            raise ValueError("give exactly one of 'physical' or 'dimensionless' inputs")
        if self.t is not None:
            if len(self.t) == 0 or not all(math.isfinite(x) and x >= 0 for x in self.t):
                raise ValueError("t must be a non-empty list of finite times >= 0")
        return self


def _resolve_law(request: PredictRequest, law: FittedLaw | None) -> FittedLaw:
    if law is not None:
        return law
    if request.law == "paper":
        return paper_law()
    raise ValueError(f"law: {request.law!r} is not known here; pass its FittedLaw")


def predict(request: PredictRequest | dict, law: FittedLaw | None = None) -> dict:
    """Floc size versus time from the law, as a JSON-safe dict.

    Physical inputs: D_f_um [um] versus t_s [s], with the dimensionless inputs
    used, the scales L [m], U0 [m/s], T [s], N_max, b (model units) and
    b_per_s [1/s]. Dimensionless inputs: D_f in units of L versus model time.
    ``warnings`` lists inputs outside the paper's Table 1 ranges.
    """
    if not isinstance(request, PredictRequest):
        request = PredictRequest.model_validate(request)
    law = _resolve_law(request, law)
    if request.physical is not None:
        p = request.physical
        dim = units.to_dimensionless(
            G=p.G,
            rho_f=p.rho_f,
            mu=p.mu,
            D_p=p.D_p,
            rho_p=p.rho_p,
            A_H=p.A_H,
            c=p.c,
            W=p.W,
            g=p.g,
            c_to_phi=request.c_to_phi,
        )
        T, D_p, cap = dim["T"], p.D_p, None
        inputs = {k: dim[k] for k in ("St", "Co", "D", "phi", "rho_s", "W")}
    else:
        d = request.dimensionless
        inputs = {k: getattr(d, k) for k in ("St", "Co", "D", "phi", "rho_s", "W")}
        T, D_p, cap = 1.0, d.D, d.N
    nmax = float(n_max(**inputs, N=cap, a1=request.a1, law=law))
    b = float(b_coefficient(**inputs, a2=request.a2, law=law))
    n_int = 1.0 if request.D_0 is None else (request.D_0 / D_p) ** request.n_f
    if n_int < 1.0:
        raise ValueError(f"D_0={request.D_0} is smaller than the primary particle D_p={D_p}")
    if request.t is not None:
        t_model = np.asarray(request.t, dtype=float) / T
    else:
        ratio = nmax / n_int
        span = math.log(100.0 * abs(ratio - 1.0)) if abs(ratio - 1.0) > 0.01 else 5.0
        t_model = np.linspace(0.0, max(span, 1.0) / abs(b), request.n_t)
    nb = nbar(t_model, nmax, b, n_int)
    d_f = floc_diameter(nb, D_p, request.n_f)
    out = {
        "law": law.id,
        "a1": request.a1,
        "a2": request.a2,
        "n_f": request.n_f,
        "dimensionless": {k: float(v) for k, v in inputs.items()},
        "N_int": float(n_int),
        "N_max": nmax,
        "b": b,
        "t": t_model.tolist(),
        "Nbar": nb.tolist(),
        "warnings": table1_warnings(inputs),
    }
    if request.physical is not None:
        out.update(
            {
                "c_to_phi": request.c_to_phi,
                "scales": {"L_m": dim["L"], "U0_m_per_s": dim["U0"], "T_s": dim["T"]},
                "b_per_s": b / T,
                "t_s": (t_model * T).tolist(),
                "D_f_um": (d_f * 1e6).tolist(),
                "D_f_eq_um": float(floc_diameter(nmax, D_p * 1e6, request.n_f)),
            }
        )
    else:
        out.update(
            {
                "D_f": d_f.tolist(),
                "D_f_eq": float(floc_diameter(nmax, D_p, request.n_f)),
                "N_cap": cap,
            }
        )
    return out
