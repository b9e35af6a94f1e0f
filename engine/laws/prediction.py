"""Predictions for a suspension: the request model and floc size versus time.

:class:`PredictRequest` (the ``predict`` process's input) gives physical
(SI) or dimensionless inputs; :func:`predict` evaluates a law for them and
returns a JSON-safe dict.
"""

from __future__ import annotations

import functools
import math
import sys
from typing import Literal

import numpy as np
from floclab.engine.calibration import units
from floclab.engine.laws.evaluation import (
    FittedLaw,
    b_logs,
    floc_diameter,
    log_inputs,
    n_max_logs,
    nbar,
    shared_paper_law,
    table1_warnings,
)
from pydantic import BaseModel, ConfigDict, Field, model_validator


class PhysicalInputs(BaseModel):
    """A suspension in SI units (water at 20 C by default)."""

    model_config = ConfigDict(extra="forbid")

    G: float = Field(gt=0, le=1e5, description="turbulent shear rate G [1/s]")
    rho_f: float = Field(998.2, gt=0, le=1e5, description="fluid density [kg/m^3]")
    mu: float = Field(1.0e-3, gt=0, lt=10, description="dynamic viscosity [Pa s]")
    D_p: float = Field(gt=0, lt=1e-3, description="primary particle diameter [m] (5 um = 5e-6)")
    rho_p: float = Field(2650.0, gt=0, le=1e5, description="particle density [kg/m^3]")
    A_H: float = Field(1e-20, gt=0, lt=1e-17, description="Hamaker constant [J]")
    c: float = Field(gt=0, lt=100, description="mass concentration [kg/m^3] (50 mg/l = 0.05)")
    W: float | None = Field(
        None, ge=0, le=1e3, description="dimensionless settling velocity; default: Stokes v_s / U0"
    )
    g: float = Field(units.GRAVITY, ge=0, le=1e3, description="gravity [m/s^2]")


class DimensionlessInputs(BaseModel):
    """The model's inputs directly (docs/model.md §1.2)."""

    model_config = ConfigDict(extra="forbid")

    St: float = Field(gt=0, le=1e6, description="Stokes number")
    Co: float = Field(gt=0, le=1e3, description="cohesive number")
    D: float = Field(gt=0, lt=1, description="primary particle diameter in L")
    phi: float = Field(gt=0, lt=1, description="pseudo volume fraction")
    rho_s: float = Field(gt=0, le=1e3, description="density ratio")
    W: float = Field(0.0, ge=0, le=1e3, description="settling velocity v_s / U0")
    N: float | None = Field(None, ge=1, le=1e15, description="particles in the box: caps N_max")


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
    t: list[float] | None = Field(
        None, max_length=100_000, description="output times (s, or model units)"
    )
    n_t: int = Field(101, ge=2, le=100_000, description="points of the default time grid")
    law: str | None = Field(
        None,
        min_length=1,
        max_length=64,
        description="law id ('paper', 'floclab' or a stored fitted law); default: the "
        "calibration's law, else 'paper'",
    )
    calibration: str | None = Field(
        None,
        min_length=1,
        max_length=64,
        description="id of a calibration (model 'paper') whose a1, a2 and law are used; "
        "default: the law's calibration on the laboratory series when a1 and a2 are not "
        "given; 'none' for a1 = a2 = 1 (the law as printed)",
    )
    a1: float | None = Field(
        None, gt=0, le=1e6, description="N_max calibration factor (no calibration)"
    )
    a2: float | None = Field(
        None, gt=0, le=1e6, description="b calibration factor (no calibration)"
    )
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
        explicit = self.a1 is not None or self.a2 is not None
        if explicit and self.calibration not in (None, NO_CALIBRATION):
            raise ValueError("give either a calibration or a1/a2, not both")
        return self

    def law_id(self, calibration: dict | None = None) -> str:
        """The law this request evaluates: its own, else its calibration's, else the paper's."""
        if self.law is not None:
            return self.law
        if calibration is not None and calibration.get("law_id"):
            return str(calibration["law_id"])
        return "paper"

    def wants_default_calibration(self) -> bool:
        """No coefficients and no calibration named: the law's laboratory calibration."""
        return self.calibration is None and self.a1 is None and self.a2 is None


#: log of the largest float: a floc count beyond it cannot be represented
_LOG_FLOAT_MAX = math.log(sys.float_info.max)

#: ``calibration`` value for the uncalibrated law (a1 = a2 = 1)
NO_CALIBRATION = "none"


def _validation_note(law_id: str, calibration_id: str | None = None) -> str:
    """Where the law, calibrated as ``calibration_id`` is, predicts held-out laboratory
    series worse than the best classical model calibrated the same way (``floclab
    validate``), that, with the numbers (engine.io.shipped.validation_note)."""
    from floclab.engine.io import shipped

    return shipped.validation_note(law_id, calibration_id)


def calibration_coefficients(request: PredictRequest, calibration: dict | None) -> dict:
    """a1, a2 and where they come from: {a1, a2, calibration (id or None), note}.

    ``calibration``: the stored (or shipped) calibration the request names or
    defaults to ({id, name, model, law_id, result}); None for explicit a1, a2
    or the uncalibrated law.
    """
    law_id = request.law_id(calibration)
    if calibration is not None:
        if calibration.get("model") != "paper":
            raise ValueError(
                f"calibration {calibration['id']!r} calibrates the {calibration.get('model')} "
                "model, not a flocculation law: use a calibration of model 'paper'"
            )
        if calibration.get("law_id") != law_id:
            raise ValueError(
                f"calibration {calibration['id']!r} was fitted with law "
                f"{calibration.get('law_id')!r}, the request asks for law {law_id!r}"
            )
        coeffs = calibration["result"]["coefficients"]
        return {
            "a1": float(coeffs["a1"]),
            "a2": float(coeffs["a2"]),
            "calibration": calibration["id"],
            "note": f"law {law_id!r} with calibration {calibration['id']!r} "
            f"({calibration.get('name', '')}): a1 = {coeffs['a1']:.4g}, a2 = {coeffs['a2']:.4g}"
            + _validation_note(law_id, calibration["id"]),
        }
    a1 = 1.0 if request.a1 is None else request.a1
    a2 = 1.0 if request.a2 is None else request.a2
    how = "given" if (request.a1 is not None or request.a2 is not None) else "uncalibrated"
    return {
        "a1": a1,
        "a2": a2,
        "calibration": None,
        "note": f"law {law_id!r}, {how} a1 = {a1:.4g}, a2 = {a2:.4g} (no calibration)",
    }


def resolve_law(law_id: str, law: FittedLaw | None = None) -> FittedLaw:
    """The law of an id: ``law`` when given (the caller resolved a stored one), else
    the paper's or floclab's shipped law; ValueError for any other id."""
    if law is not None:
        return law
    if law_id == "paper":
        return shared_paper_law()  # read only here: one instance for every prediction
    if law_id == "floclab":
        return shipped_floclab_law()
    raise ValueError(f"law: {law_id!r} is not known here; pass its FittedLaw")


@functools.lru_cache(maxsize=1)
def shipped_floclab_law() -> FittedLaw:
    """floclab's shipped law (engine.io.shipped) as a FittedLaw, built once per process
    (read only: its surrogate's factorisation is cached on it, so every prediction
    shares it)."""
    from floclab.engine.io import shipped

    return FittedLaw.model_validate(shipped.floclab_law_document()["law"])


_resolve_law = resolve_law


def _resolve_calibration(request: PredictRequest, calibration: dict | None) -> dict | None:
    if calibration is not None or request.calibration == NO_CALIBRATION:
        return calibration
    from floclab.engine.io import shipped

    if request.calibration is not None:
        item = shipped.calibration_coefficients(request.calibration)
        if item is not None:
            return item
        raise ValueError(f"calibration: {request.calibration!r} is not known here; pass it")
    if request.wants_default_calibration():
        return shipped.default_calibration(request.law_id())
    return None


#: half-step in ln G and ln c of the implied slopes' central differences
_SLOPE_STEP = 0.01


def physical_slopes(request: PredictRequest, law: FittedLaw, a1: float) -> dict:
    """d ln D_eq / d ln G and d ln D_eq / d ln c at the request's suspension.

    D_eq = D_p N_max^(1/n_f): the slope is (sum_k e_k d ln x_k / d ln G) / n_f
    over the law's inputs x_k (St, D and W move with G; phi with c), taken
    by central differences of the law itself (so interactions and soft
    bounds count). Interval: the law's 95 % exponent intervals propagated
    as independent errors, sqrt(sum (half-width_k d ln x_k / d ln G)^2) / n_f;
    None when the law carries none (the paper's law). The calibration's a1
    and a2 do not move either slope.
    """
    p = request.physical
    assert p is not None
    base = {k: getattr(p, k) for k in ("G", "rho_f", "mu", "D_p", "rho_p", "A_H", "c", "W", "g")}
    moved_logs = []  # G up, G down, c up, c down: one evaluation of the law for the four
    for var in ("G", "c"):
        for sign in (1.0, -1.0):
            moved = {**base, var: base[var] * math.exp(sign * _SLOPE_STEP)}
            dim = units.to_dimensionless(**moved, c_to_phi=request.c_to_phi)
            moved_logs.append(log_inputs(*(dim[k] for k in ("St", "Co", "D", "phi", "rho_s", "W"))))
    batch = {k: np.array([float(lg[k]) for lg in moved_logs]) for k in moved_logs[0]}
    ln_n = np.log(np.asarray(n_max_logs(batch, None, a1, law), dtype=float))
    out = {}
    for i, var in enumerate(("G", "c")):
        logs_at = moved_logs[2 * i : 2 * i + 2]
        value = float(ln_n[2 * i] - ln_n[2 * i + 1]) / (2 * _SLOPE_STEP) / request.n_f
        ci = law.n_max.exponents_ci
        interval = None
        if ci:
            var2 = 0.0
            for key, (lo, hi) in ci.items():
                dx = float(logs_at[0][key] - logs_at[1][key]) / (2 * _SLOPE_STEP)
                var2 += ((hi - lo) / 2 * dx) ** 2
            half = math.sqrt(var2) / request.n_f
            interval = [value - half, value + half]
        out[f"d_ln_D_eq_d_ln_{var}"] = {
            "value": value,
            "interval": interval,
            "interval_from": "the law's 95 % exponent intervals, propagated"
            if interval is not None
            else "none: the law carries no exponent intervals",
        }
    return out


def _uncertainty(law: FittedLaw, logs, cap, a1, a2, D_p, n_f, *, physical: bool) -> dict:
    """New fields of a prediction: who answered, its 95 % intervals, the distance from the
    design and the local exponents (docs/analysis.md "floclab's law")."""
    sur = law.surrogate
    if sur is None:
        return {"answered_by": "power law"}
    from floclab.engine.laws.evaluation import INPUTS
    from floclab.engine.laws.surrogate import Z95

    # the query (row 0, with its interval) and a +-h step in each ln-input (values only),
    # in one evaluation
    h = 1e-3
    base = {k: float(np.asarray(v)) for k, v in logs.items()}
    pts = [base]
    for k in INPUTS:
        pts.append({**base, k: base[k] + h})
        pts.append({**base, k: base[k] - h} if k != "W1" or base[k] >= h else dict(base))
    batch = {k: np.array([p[k] for p in pts]) for k in INPUTS}
    query = {k: np.array([v]) for k, v in base.items()}
    pn = sur.n_max_prediction(batch, var_rows=1)
    lv = np.asarray(pn.log_value)[1:]
    pb = sur.b_prediction(query) if sur.b is not None else None
    local = {}
    for j, k in enumerate(INPUTS):
        step = 2 * h if (k != "W1" or base[k] >= h) else h
        local[k] = float((lv[2 * j] - lv[2 * j + 1]) / step)
    inside = bool(np.asarray(pn.in_range)[0])
    ln_a1 = math.log(a1)

    def bounded(log_n):
        v = math.exp(log_n + ln_a1)
        if cap is not None:
            v = min(v, float(cap))
        return max(v, 1.0)

    m, sd, sd_run = float(np.asarray(pn.log_value)[0]), float(pn.sd_mean[0]), float(pn.sd_run[0])
    n_ci = [bounded(m - Z95 * sd), bounded(m + Z95 * sd)]
    unc: dict = {
        "method": "Gaussian-process predictive interval over the design points"
        if inside
        else "Gaussian-process interval at the design's edge plus the bootstrap (over design "
        "points) of the closed form's change from the edge",
        "sd_ln_N_max": sd,
        "N_max_95": n_ci,
    }
    if cap is not None:
        unc["N_max_one_run_95"] = [bounded(m - Z95 * sd_run), bounded(m + Z95 * sd_run)]
    if pb is not None:
        bm, bsd = float(np.asarray(pb.log_value)[0]), float(pb.sd_mean[0])
        unc["sd_ln_b"] = bsd
        unc["b_95"] = sorted([-a2 * math.exp(bm - Z95 * bsd), -a2 * math.exp(bm + Z95 * bsd)])
    key, scale = ("D_f_eq_um_95", D_p * 1e6) if physical else ("D_f_eq_95", D_p)
    unc[key] = [float(floc_diameter(v, scale, n_f)) for v in n_ci]
    dist = sur.distance(query)
    outside = {
        k: float(np.asarray(v)[0]) for k, v in dist["outside"].items() if np.asarray(v)[0] > 0
    }
    return {
        "answered_by": "surrogate"
        if inside
        else "closed form, extrapolated from the design's edge",
        "extrapolation_rule": None if inside else sur.rule,
        "uncertainty": unc,
        "design_distance": {
            "nearest_design_point": float(np.asarray(dist["nearest"])[0]),
            "design_median_spacing": sur.design_nn_median,
            "units": "length scales of the surrogate's kernel (standardised features)",
            "outside_range": outside,
            "outside_units": "ln(x / bound) for St, Co, D, phi, rho_s; W - bound for W",
        },
        "local_exponents": local,
    }


def predict(
    request: PredictRequest | dict,
    law: FittedLaw | None = None,
    calibration: dict | None = None,
) -> dict:
    """Floc size versus time from the law, as a JSON-safe dict.

    Physical inputs: D_f_um [um] versus t_s [s], with the dimensionless inputs
    used, the scales L [m], U0 [m/s], T [s], N_max, b (model units) and
    b_per_s [1/s]. Dimensionless inputs: D_f in units of L versus model time.
    ``law`` and ``calibration`` (a stored calibration dict) are what the
    request names, resolved by the caller (the service's stores); left None,
    the shipped ones are used ('paper', 'floclab', the laboratory-series
    calibrations). Without a1, a2 or a calibration, the law's calibration
    on the laboratory series applies (``calibration`` and ``note`` in the
    result say which). ``warnings`` lists inputs outside the campaign's
    (Table 1) range, where the law is extrapolated.
    """
    if not isinstance(request, PredictRequest):
        request = PredictRequest.model_validate(request)
    calibration = _resolve_calibration(request, calibration)
    coeffs = calibration_coefficients(request, calibration)
    law = _resolve_law(request.law_id(calibration), law)
    a1, a2 = coeffs["a1"], coeffs["a2"]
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
        assert d is not None  # the request's validator asks for exactly one kind
        inputs = {k: getattr(d, k) for k in ("St", "Co", "D", "phi", "rho_s", "W")}
        T, D_p, cap = 1.0, d.D, d.N
    logs = log_inputs(**inputs)  # once for both parts of the law (n_max, b_coefficient)
    nmax = float(n_max_logs(logs, cap, a1, law))
    b = float(b_logs(logs, inputs["St"], a2, law))
    if request.D_0 is not None and request.n_f * math.log(request.D_0 / D_p) > _LOG_FLOAT_MAX:
        # (D_0 / D_p) ** n_f would overflow: an initial floc of over 1e308 particles
        raise ValueError(
            f"D_0={request.D_0} is too large for D_p={D_p}: an initial floc of "
            f"(D_0/D_p)**n_f > 1e308 primary particles"
        )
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
    warnings = table1_warnings(inputs)
    extra = _uncertainty(
        law, logs, cap, a1, a2, D_p, request.n_f, physical=request.physical is not None
    )
    out = {
        "law": law.id,
        "calibration": coeffs["calibration"],
        "a1": a1,
        "a2": a2,
        "note": coeffs["note"],
        "n_f": request.n_f,
        "dimensionless": {k: float(v) for k, v in inputs.items()},
        "N_int": float(n_int),
        "N_max": nmax,
        "b": b,
        "t": t_model.tolist(),
        "Nbar": nb.tolist(),
        "warnings": warnings,
        "in_campaign_range": not warnings,
        **extra,
    }
    if request.physical is not None:
        out.update(physical_slopes(request, law, a1))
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
