"""Calibrate each model on chosen laboratory series, predict the others.

docs/model.md §13. A model's calibration (:func:`fit`) is joint over its
training series, in two stages that follow the models' structure
(:mod:`.models`):

1. the level on the equilibrium sizes: least squares of ln(D50 predicted /
   D50 published) over the training series, with one level per sediment
   group (``grouped``: a1 for a law, F_y for a classical model, whose
   k_A'/k_B' is shared; the first group's F_y is held at 1e-10 N, as only
   (k_A'/k_B') F_y^q is determined there) or one for all; for a law n_f
   may be fitted with it (``fit_n_f``);
2. the rate, shared by every series (a2, or the scale of k_A', k_B'), on the
   time series: least squares of ln(D predicted / D measured) at up to
   :data:`TIME_POINTS` log-spaced times per series.

Every series starts at its first measurement (t0, D0). The percentile a
series reports is predicted through :mod:`.distribution` with the
log-width fitted on the training series.

Schemes (:func:`validate`): leave-one-series-out over the compared series
(each predicted by a calibration on all the others, grouped), and
leave-one-family-out (a family predicted by a calibration on the other
families; its group's level is unknown there, so one level for all), beside
the in-sample calibration on every compared series. Runs with prior shear
(Tran et al. 2018) are never trained on: they are predicted by the
calibration on all compared series and scored apart (the law predicts one
equilibrium; the same suspension with prior shear settles to much smaller
flocs).

Errors: equilibrium, median over held-out series of |ln(D_pred / D_obs)|
(D50 against the published equilibrium; D16 and D84 against the late-time
median); time series, the rms of D_pred - D_obs [um] over a series' points,
median over series. Slopes: measured d ln D_eq / d ln G (Strom & Keyvani
2016) and d ln D_eq / d ln c (Tran et al. 2018), OLS with 95 % intervals,
against each model's implied slope at the family's central conditions,
with the range over the leave-one-series-out calibrations as its interval.

Long module: the joint calibration (:func:`fit`, its two stages) and the
held-out validation that reads it (predictions, errors, slopes, the summary,
the width check) are one procedure (docs/model.md §13), here in its order.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any, Literal

import numpy as np
from floclab.engine import laws
from floclab.engine.calibration import units
from floclab.engine.validation import distribution, models
from floclab.engine.validation.series import LabSeries, load_series
from pydantic import BaseModel, ConfigDict, Field, model_validator
from scipy import optimize, stats

#: time points per series in the rate fit (log-spaced over the series)
TIME_POINTS = 40
#: the percentiles validated (each where a series reports it: tks2018 all five,
#: ks2014 D16 to D84, sk2016 D50)
STATISTICS = ("D05", "D16", "D50", "D84", "D95")
#: the laboratory series of the shipped default calibrations (engine.calibration.fit)
LAB_SERIES = "ks2014-ps2"
#: n_f bounds when fitted
N_F_BOUNDS = (1.5, 3.0)


@dataclasses.dataclass
class Fit:
    """A model calibrated on ``train`` (ln coefficients; see the module docstring)."""

    model: str
    train: list[str]
    groups: list[str]
    grouped: bool
    n_f: float
    n_f_se: float | None
    level: dict[str, float]  # group -> ln a1 (law) or ln F_y (classical)
    ln_R: float | None  # classical: ln(k_A'/k_B')
    ln_rate: float  # law: ln a2; classical: ln s
    width: dict
    bridge: models.Bridge = models.DEFAULT_BRIDGE  # a law's; the classical models take G as is
    bridge_se: dict[str, float] | None = None  # se of ln shear_ratio, ln vortex_size when fitted

    def level_of(self, group: str) -> float:
        if group in self.level:
            return self.level[group]
        return float(np.mean(list(self.level.values())))

    def coefficients(self) -> dict[str, Any]:
        """The fitted coefficients by name (group levels as ``{group: value}``)."""
        if models.kind(self.model) == "law":
            return {
                "a1": {g: math.exp(v) for g, v in self.level.items()},
                "a2": math.exp(self.ln_rate),
                "n_f": self.n_f,
            }
        k_B = models.K_REF * math.exp(self.ln_rate)
        assert self.ln_R is not None
        return {
            "k_A": k_B * math.exp(self.ln_R),
            "k_B": k_B,
            "F_y": {g: math.exp(v) for g, v in self.level.items()},
            "n_f": self.n_f,
        }


def _group(s: LabSeries, grouped: bool) -> str:
    return s.group if grouped else "all"


def _thin(s: LabSeries, n: int = TIME_POINTS) -> np.ndarray:
    ok = np.flatnonzero(np.isfinite(s.sizes_um["D50"]))
    ok = ok[ok > 0]
    pick = np.unique(np.geomspace(1, ok.size, n).astype(int) - 1)
    return ok[pick]


def _factor(model: str, s: LabSeries, statistic: str, sigma: float, n_f: float) -> float:
    return distribution.reported_factor(models.kind(model), statistic, sigma, n_f, s.weighting)


def fit(
    model: str,
    train: list[LabSeries],
    *,
    grouped: bool = True,
    fit_n_f: bool = False,
    law: laws.FittedLaw | None = None,
    engine: Any = None,
    width_terms: bool = True,
    bridge: models.Bridge = models.DEFAULT_BRIDGE,
    fit_bridge: bool = False,
    width_source: str = "lab",
) -> Fit:
    """Calibrate ``model`` jointly on ``train`` (module docstring). A law is put
    into the model flow through ``bridge``; with ``fit_bridge`` its shear ratio
    and vortex size are fitted with the levels on the equilibria (within a
    factor :data:`BRIDGE_FACTOR` of ``bridge``'s), with their standard errors
    (inf where the equilibria do not determine them)."""
    if not train:
        raise ValueError("no training series")
    m = engine if engine is not None else models.model_for(model, law)
    groups = sorted({_group(s, grouped) for s in train})
    campaign = distribution.campaign_fit() if width_source == "campaign" else None
    if width_source == "campaign" and campaign is None:
        raise ValueError("width_source 'campaign': floclab ships no campaign widths")
    width = campaign or distribution.fit_width(train, terms_allowed=width_terms)
    sig = [distribution.width_for(width, s, models.N_F, bridge) for s in train]
    obs = np.log([s.equilibrium_um["D50"] for s in train])
    gi = np.array([groups.index(_group(s, grouped)) for s in train])
    n_f_se = None
    bridge_se = None
    fitted_bridge = bridge
    if isinstance(m, models.LawModel):
        ln_n1_fixed = np.array([m.logs(s.G, s.c, s.D_p, bridge)[0] for s in train])
        ln_dp = np.log([s.D_p * 1e6 for s in train])
        s2 = np.array(sig) ** 2
        k = np.array([distribution.WEIGHT_EXPONENT[s.weighting] for s in train])
        ng = len(groups)

        def unpack(x):
            n_f = x[ng] if fit_n_f else models.N_F
            if not fit_bridge:
                return n_f, bridge, ln_n1_fixed
            j = ng + int(fit_n_f)
            br = dataclasses.replace(
                bridge,
                shear_ratio=bridge.shear_ratio * math.exp(x[j]),
                vortex_size=bridge.vortex_size * math.exp(x[j + 1]),
            )
            return n_f, br, np.array([m.logs(s.G, s.c, s.D_p, br)[0] for s in train])

        # the campaign's width of the diameters is sigma_N / n_f: it moves with n_f
        sig_n = np.array(sig) * models.N_F if campaign is not None else None

        def resid(x):
            n_f, _br, ln_n1 = unpack(x)
            w2 = s2 if sig_n is None else (sig_n / n_f) ** 2
            return ln_dp + (x[:ng][gi] + ln_n1) / n_f + (k - n_f / 2) * w2 - obs

        L0 = [
            float(np.mean(models.N_F * (obs - ln_dp - (k - 1.25) * s2)[gi == g]
                          - ln_n1_fixed[gi == g]))
            for g in range(ng)
        ]  # fmt: skip
        x0 = np.array(L0 + ([models.N_F] if fit_n_f else []) + ([0.0, 0.0] if fit_bridge else []))
        span = math.log(BRIDGE_FACTOR)
        lo = [-np.inf] * ng + ([N_F_BOUNDS[0]] if fit_n_f else []) + [-span] * 2 * fit_bridge
        hi = [np.inf] * ng + ([N_F_BOUNDS[1]] if fit_n_f else []) + [span] * 2 * fit_bridge
        sol = optimize.least_squares(resid, x0, bounds=(lo, hi), xtol=1e-12, ftol=1e-12)
        n_f, fitted_bridge, _ = unpack(sol.x)
        n_f = float(n_f)
        if fit_n_f or fit_bridge:
            se = _standard_errors(sol, obs.size)
            if fit_n_f:
                n_f_se = float(se[ng])
            if fit_bridge:
                j = ng + int(fit_n_f)
                bridge_se = {"ln_shear_ratio": float(se[j]), "ln_vortex_size": float(se[j + 1])}
                if not all(v < span for v in bridge_se.values()):
                    # the equilibria do not determine it within its bounds (a power
                    # law: a1 absorbs it): the given bridge stays, its errors say why
                    undetermined = fit(
                        model, train, grouped=grouped, fit_n_f=fit_n_f, engine=m,
                        width_terms=width_terms, bridge=bridge, fit_bridge=False,
                        width_source=width_source,
                    )  # fmt: skip
                    return dataclasses.replace(undetermined, bridge_se=bridge_se)
        level = {g: float(sol.x[i]) for i, g in enumerate(groups)}
        ln_R = None
    else:
        assert isinstance(m, models.ClassicalModel)
        n_f = models.N_F

        def resid(x):
            out = np.empty(len(train))
            for i, s in enumerate(train):
                g = gi[i]
                F_y = models.F_Y if g == 0 else math.exp(x[g])
                need, slope = m.ln_R_for(s, math.exp(obs[i]), F_y)
                out[i] = (x[0] - need) / slope
            return out

        need0 = np.mean([m.ln_R_for(s, math.exp(o), models.F_Y)[0] for s, o in zip(train, obs)])
        x0 = np.array([need0] + [math.log(models.F_Y)] * (len(groups) - 1))
        sol = optimize.least_squares(resid, x0, x_scale=1.0, xtol=1e-10, ftol=1e-10)
        ln_R = float(sol.x[0])
        level = {g: (math.log(models.F_Y) if i == 0 else float(sol.x[i])) for i, g in
                 enumerate(groups)}  # fmt: skip
    # stage 2: the shared rate on the time series (the width at the fitted n_f and bridge)
    sig = [distribution.width_for(width, s, n_f, fitted_bridge) for s in train]
    pts = [_thin(s) for s in train]
    if isinstance(m, models.LawModel):
        prep = []
        for s, sg, idx in zip(train, sig, pts):
            f = _factor(model, s, "D50", sg, n_f)
            D0 = s.sizes_um["D50"][0] / f
            prep.append((s, idx, f, D0, level[_group(s, grouped)]))

        def cost(ln_a2):
            r = [
                np.log(
                    m.curve_um(s, s.t_s[idx], L, ln_a2, n_f, D0, fitted_bridge)
                    * f / s.sizes_um["D50"][idx]
                )
                for s, idx, f, D0, L in prep
            ]  # fmt: skip
            return float(np.sum(np.concatenate(r) ** 2))

        centre = 0.0
    else:
        assert isinstance(m, models.ClassicalModel) and ln_R is not None
        units_ = []
        for s, idx in zip(train, pts):
            F_y = math.exp(level[_group(s, grouped)])
            D0 = float(s.sizes_um["D50"][0])
            units_.append((s, idx, m.unit_curve(s, ln_R, F_y, D0), D0))

        def cost(ln_s):
            r = [
                np.log(m.at_rate(u, s.t_s[idx], s.t_s[0], ln_s, D0) / s.sizes_um["D50"][idx])
                for s, idx, u, D0 in units_
            ]
            return float(np.sum(np.concatenate(r) ** 2))

        centre = 0.0
    grid = np.linspace(centre - 14, centre + 14, 29)
    best = grid[int(np.argmin([cost(x) for x in grid]))]
    res = optimize.minimize_scalar(cost, bounds=(best - 1, best + 1), method="bounded",
                                   options={"xatol": 1e-4})  # fmt: skip
    return Fit(
        model=model,
        train=[s.id for s in train],
        groups=groups,
        grouped=grouped,
        n_f=n_f,
        n_f_se=n_f_se,
        level=level,
        ln_R=ln_R,
        ln_rate=float(res.x),
        width=width,
        bridge=fitted_bridge,
        bridge_se=bridge_se,
    )


#: the bridge's constants changed one at a time for the slopes' sensitivity
BRIDGE_PROBES = {
    "shear_ratio x2": lambda b: {"shear_ratio": 2 * b.shear_ratio},
    "vortex_size x2": lambda b: {"vortex_size": 2 * b.vortex_size},
    "c_to_phi other": lambda b: {"c_to_phi": "spacing" if b.c_to_phi == "volume" else "volume"},
}
#: the fitted bridge stays within this factor of the given one (each of its two numbers)
BRIDGE_FACTOR = 10.0
#: J^T J worse conditioned than this: the parameters are not determined separately
ILL_CONDITIONED = 1e10


def _standard_errors(sol, n_obs: int) -> np.ndarray:
    """Standard errors of a least-squares fit's parameters from its Jacobian; inf for
    every parameter when J^T J is singular (a direction the data do not see: a
    pseudo-inverse would report a small error there)."""
    jtj = sol.jac.T @ sol.jac
    if not np.all(np.isfinite(jtj)) or np.linalg.cond(jtj) > ILL_CONDITIONED:
        return np.full(sol.x.size, np.inf)
    dof = max(n_obs - sol.x.size, 1)
    cov = np.linalg.inv(jtj) * (2 * sol.cost / dof)
    return np.sqrt(np.maximum(np.diag(cov), 0.0))


def predict(fitted: Fit, s: LabSeries, engine: Any, *, curve: bool = True) -> dict:
    """The fitted model's prediction for series ``s``: equilibrium of each
    statistic it reports [um] and, with ``curve``, D50(t) at its times [um]."""
    g = _group(s, fitted.grouped)
    sigma = distribution.width_for(fitted.width, s, fitted.n_f, fitted.bridge)
    if isinstance(engine, models.LawModel):
        base = engine.equilibrium_um(s.G, s.c, s.D_p, fitted.level_of(g), fitted.n_f, fitted.bridge)
    else:
        assert fitted.ln_R is not None
        base = engine.equilibrium_um(s, fitted.ln_R, math.exp(fitted.level_of(g)))
    eq = {
        st: base * _factor(fitted.model, s, st, sigma, fitted.n_f)
        for st in s.sizes_um
        if st in STATISTICS
    }
    out: dict[str, Any] = {"equilibrium_um": eq, "sigma": sigma, "group_known": g in fitted.level}
    if curve:
        f = _factor(fitted.model, s, "D50", sigma, fitted.n_f)
        D0 = float(s.sizes_um["D50"][0])
        if isinstance(engine, models.LawModel):
            D = engine.curve_um(
                s, s.t_s, fitted.level_of(g), fitted.ln_rate, fitted.n_f, D0 / f, fitted.bridge
            )
            out["curve_um"] = D * f
        else:
            assert fitted.ln_R is not None
            m = engine.floc(s, fitted.ln_R, math.exp(fitted.level_of(g)), fitted.ln_rate)
            out["curve_um"] = m.solve(s.t_s, max(D0 * 1e-6, s.D_p), float(s.t_s[0])) * 1e6
    return out


def series_errors(s: LabSeries, pred: dict) -> dict:
    """|ln(D_pred / D_obs)| per statistic at equilibrium and the time series' rms [um]."""
    eq = {
        st: abs(math.log(v / s.equilibrium_um[st]))
        for st, v in pred["equilibrium_um"].items()
        if st in s.equilibrium_um
    }
    out: dict[str, Any] = {"equilibrium_abs_ln": eq}
    if "curve_um" in pred:
        obs = s.sizes_um["D50"]
        ok = np.isfinite(obs)
        out["rms_um"] = float(np.sqrt(np.mean((pred["curve_um"][ok] - obs[ok]) ** 2)))
    return out


def implied_slope(fitted: Fit, engine: Any, s: LabSeries, variable: str, h: float = 0.05) -> float:
    """d ln D50_pred / d ln (G or c) at the conditions of ``s`` (central difference)."""
    vals = []
    for sign in (1, -1):
        f = math.exp(sign * h)
        moved = dataclasses.replace(
            s, G=s.G * f if variable == "G" else s.G, c=s.c * f if variable == "c" else s.c
        )
        vals.append(math.log(predict(fitted, moved, engine, curve=False)["equilibrium_um"]["D50"]))
    return (vals[0] - vals[1]) / (2 * h)


def measured_slope(series: list[LabSeries], variable: str) -> dict | None:
    """OLS slope of ln D50_eq on ln G or ln c, with its 95 % interval."""
    x = np.log([s.G if variable == "G" else s.c for s in series])
    y = np.log([s.equilibrium_um["D50"] for s in series])
    if x.size < 3 or np.ptp(x) == 0:
        return None
    r = stats.linregress(x, y)
    half = float(stats.t.ppf(0.975, x.size - 2) * r.stderr)
    return {
        "value": float(r.slope),
        "interval": [float(r.slope - half), float(r.slope + half)],
        "n": int(x.size),
        "series": [s.id for s in series],
    }


def _median(values: list[float]) -> float | None:
    return float(np.median(values)) if values else None


def summarize(rows: list[dict], *, by_family: bool = True) -> dict:
    """Median errors over the rows (one per held-out series), and per family."""
    out: dict[str, Any] = {"n_series": len(rows)}
    if by_family:
        out["families"] = {
            fam: summarize([r for r in rows if r["family"] == fam], by_family=False)
            for fam in sorted({r["family"] for r in rows})
        }
    for st in STATISTICS:
        vals = [r["errors"]["equilibrium_abs_ln"][st] for r in rows
                if st in r["errors"]["equilibrium_abs_ln"]]  # fmt: skip
        out[f"{st}_median_abs_ln"] = _median(vals)
        out[f"{st}_n"] = len(vals)
    rms = [r["errors"]["rms_um"] for r in rows if "rms_um" in r["errors"]]
    out["rms_um_median"] = _median(rms)
    return out


#: a family's central conditions for the implied slopes, and the series it is measured on
SLOPE_FAMILIES = {"G": ("sk2016", None), "c": ("tks2018", "non"), "c_prior": ("tks2018", "prior")}


def _central(series: list[LabSeries], family: str) -> LabSeries:
    fam = [s for s in series if s.family == family]
    G = float(np.exp(np.mean(np.log([s.G for s in fam]))))
    c = float(np.exp(np.mean(np.log([s.c for s in fam]))))
    return dataclasses.replace(fam[0], G=G, c=c)


def compared(series: list[LabSeries]) -> list[LabSeries]:
    """The series a law is compared with: all but the runs with prior shear."""
    return [s for s in series if s.history != "prior"]


def validate(
    model_ids: tuple[str, ...] = models.MODELS,
    *,
    series: list[LabSeries] | None = None,
    train: list[str] | None = None,
    fit_n_f: bool = False,
    laws_by_id: dict[str, laws.FittedLaw] | None = None,
    schemes: tuple[str, ...] = ("loso", "lofo"),
    fit_bridge: bool = False,
    c_to_phi: units.CToPhi = "volume",
) -> dict:
    """Every model through every scheme (module docstring); JSON-safe dict.

    ``train``: ids to calibrate on; then one more scheme, 'chosen', predicts
    every other series from them.
    """
    started = time.perf_counter()
    every = series if series is not None else load_series()
    comp = compared(every)
    prior = [s for s in every if s.history == "prior"]
    out: dict[str, Any] = {
        "series": [s.as_dict() for s in every],
        "compared": [s.id for s in comp],
        "shown_only": [s.id for s in prior],
        "measured_slopes": {},
        "models": {},
    }
    for key, (fam, hist) in SLOPE_FAMILIES.items():
        picked = [s for s in every if s.family == fam and s.history == hist]
        if picked:
            out["measured_slopes"][key] = measured_slope(picked, "c" if key != "G" else "G")
    bridge = models.Bridge(c_to_phi=c_to_phi)
    out["width"] = width_validation(comp, bridge)
    # the width's terms stay only where they predict held-out series better than a
    # constant; the campaign's width where it predicts them better than either
    wt = out["width"]["source"] == "terms"
    wsource = "campaign" if out["width"]["source"] == "campaign" else "lab"
    out["bridge"] = {"given": dataclasses.asdict(bridge), "fitted": fit_bridge, "fit_n_f": fit_n_f}
    kw = {"fit_n_f": fit_n_f, "width_terms": wt, "bridge": bridge, "fit_bridge": fit_bridge,
          "width_source": wsource}  # fmt: skip
    for model in model_ids:
        law = (laws_by_id or {}).get(model)
        engine = models.model_for(model, law)
        res: dict[str, Any] = {"label": models.LABELS.get(model, f"law {model}"), "schemes": {}}
        full = fit(model, comp, grouped=True, engine=engine, **kw)
        res["calibration"] = fit_document(full)
        rows_in = [_row(full, engine, s, "in-sample") for s in comp]
        res["schemes"]["in_sample"] = {"rows": rows_in, "summary": summarize(rows_in)}
        rows_prior = [_row(full, engine, s, "prior shear, not trained on") for s in prior]
        res["schemes"]["prior_shear"] = {"rows": rows_prior, "summary": summarize(rows_prior)}
        folds: list[Fit] = []
        if "loso" in schemes:
            rows = []
            for held in comp:
                f = fit(model, [s for s in comp if s.id != held.id], grouped=True,
                        engine=engine, **kw)  # fmt: skip
                folds.append(f)
                rows.append(_row(f, engine, held, "held out"))
            res["schemes"]["loso"] = {"rows": rows, "summary": summarize(rows)}
        if "lofo" in schemes:
            rows = []
            for fam in sorted({s.family for s in comp}):
                f = fit(model, [s for s in comp if s.family != fam], grouped=False,
                        engine=engine, **kw)  # fmt: skip
                rows += [_row(f, engine, s, f"family {fam} held out") for s in comp
                         if s.family == fam]  # fmt: skip
            res["schemes"]["lofo"] = {"rows": rows, "summary": summarize(rows)}
        if "loso" in schemes:
            # what a prediction's calibration is chosen by: one level for every
            # series (a prediction names no sediment group), held out one series at
            # a time, beside the laboratory-series calibration (PS2 alone); the
            # classical models too, so that a default prediction is compared with
            # a classical model that knows as little of the held-out series
            rows = []
            for held in comp:
                f = fit(model, [s for s in comp if s.id != held.id], grouped=False,
                        engine=engine, **kw)  # fmt: skip
                rows.append(_row(f, engine, held, "held out, one level"))
            res["schemes"]["loso_shared"] = {"rows": rows, "summary": summarize(rows)}
            lab = [s for s in comp if s.id == LAB_SERIES]
            if lab:
                f = fit(model, lab, grouped=False, engine=engine, **kw)
                rows = [
                    _row(f, engine, s, "predicted from PS2") for s in comp if s.id != LAB_SERIES
                ]
                res["schemes"]["lab_ps2"] = {"rows": rows, "summary": summarize(rows)}
            if models.kind(model) == "law":
                shared = fit(model, comp, grouped=False, engine=engine, **kw)
                res["joint_calibration"] = fit_document(shared)
        if train:
            chosen = [s for s in every if s.id in set(train)]
            f = fit(model, chosen, grouped=True, engine=engine, **kw)
            rows = [_row(f, engine, s, "predicted") for s in every if s.id not in set(train)]
            res["schemes"]["chosen"] = {"train": train, "rows": rows, "summary": summarize(rows)}
        res["implied_slopes"] = {}
        for key, (fam, _hist) in SLOPE_FAMILIES.items():
            if key == "c_prior" or not any(s.family == fam for s in comp):
                continue
            centre = _central(every, fam)
            var = "G" if key == "G" else "c"
            value = implied_slope(full, engine, centre, var)
            spread = [implied_slope(f, engine, centre, var) for f in folds] or [value]
            res["implied_slopes"][key] = {
                "value": value,
                "interval": [float(min(spread)), float(max(spread))],
                "at": {"G_per_s": centre.G, "c_mg_l": centre.c * 1e3},
            }
            if models.kind(model) == "law":
                # what the bridge's constants do to the slope (docs/model.md §13.1):
                # the calibration on every compared series with one constant changed
                moved = {}
                for name, change in BRIDGE_PROBES.items():
                    br = dataclasses.replace(full.bridge, **change(full.bridge))
                    moved[name] = implied_slope(dataclasses.replace(full, bridge=br), engine,
                                                centre, var)  # fmt: skip
                res["implied_slopes"][key]["bridge_moved"] = moved
        out["models"][model] = res
    out["curves"] = {
        s.id: _sampled(s, s.sizes_um["D50"], 150) for s in every
    }  # the measured D50(t), thinned, for figures
    out["seconds"] = time.perf_counter() - started
    return out


def _row(fitted: Fit, engine: Any, s: LabSeries, role: str) -> dict:
    pred = predict(fitted, s, engine)
    curve = pred.pop("curve_um")
    return {
        "series": s.id,
        "family": s.family,
        "role": role,
        "predicted_um": pred["equilibrium_um"],
        "observed_um": {k: s.equilibrium_um[k] for k in pred["equilibrium_um"]},
        "sigma": pred["sigma"],
        "group_known": pred["group_known"],
        "errors": series_errors(s, {**pred, "curve_um": curve}),
        "curve": _sampled(s, curve, 120),
    }


def _sampled(s: LabSeries, curve: np.ndarray, n: int = 60) -> dict:
    """The predicted D50(t) at about n log-spaced measurement times (for figures)."""
    idx = np.unique(np.geomspace(1, s.t_s.size, n).astype(int) - 1)
    idx = idx[np.isfinite(curve[idx])]
    return {"t_s": s.t_s[idx].tolist(), "D50_um": [float(x) for x in curve[idx]]}


def fit_document(f: Fit) -> dict:
    """What a stored calibration holds of a fit."""
    return {
        "model": f.model,
        "train": f.train,
        "groups": f.groups,
        "grouped": f.grouped,
        "coefficients": f.coefficients(),
        "n_f": f.n_f,
        "n_f_se": f.n_f_se,
        "width": f.width,
        "shared": ["a2"] if models.kind(f.model) == "law" else ["k_A", "k_B"],
        "per_group": ["a1"] if models.kind(f.model) == "law" else ["F_y"],
        "bridge": {
            **dataclasses.asdict(f.bridge),
            "se_ln": f.bridge_se,
            "determined": None
            if f.bridge_se is None
            else all(v < math.log(BRIDGE_FACTOR) for v in f.bridge_se.values()),
        }
        if models.kind(f.model) == "law"
        else None,
    }


def width_validation(comp: list[LabSeries], bridge: models.Bridge = models.DEFAULT_BRIDGE) -> dict:
    """The log-width models against the laboratories' widths: the laboratory fit
    held out by series beside a constant, and the campaign's (never fitted on a
    laboratory series; at n_f = 2.5) where floclab ships it. ``source``: the one
    with the smallest median |ln(sigma_pred / sigma_obs)|."""
    have = [s for s in comp if distribution.observed_width(s) is not None]
    campaign = distribution.campaign_fit()
    rows = []
    for held in have:
        rest = [s for s in have if s.id != held.id]
        f = distribution.fit_width(rest)
        widths = [w for s in rest if (w := distribution.observed_width(s)) is not None]
        const = float(np.exp(np.mean(np.log(widths))))
        obs = distribution.observed_width(held)
        assert obs is not None
        row = {
            "series": held.id,
            "observed": obs,
            "predicted": distribution.width(f, held.G, held.c),
            "constant": const,
        }
        if campaign is not None:
            row["campaign"] = distribution.width_for(campaign, held, models.N_F, bridge)
        rows.append(row)
    full = distribution.fit_width(have)

    def med(key):
        if not rows or key not in rows[0]:
            return None
        return _median([abs(math.log(r[key] / r["observed"])) for r in rows])

    errors = {"terms": med("predicted"), "constant": med("constant"), "campaign": med("campaign")}
    source = min((k for k, v in errors.items() if v is not None), key=lambda k: errors[k])
    return {
        "fit": full,
        "rows": rows,
        "median_abs_ln": errors["terms"],
        "constant_median_abs_ln": errors["constant"],
        "campaign_median_abs_ln": errors["campaign"],
        "campaign": None if campaign is None else {
            k: campaign["campaign"][k]
            for k in ("beta", "inputs", "n_runs", "rms_ln", "sigma_N_geomean",
                      "cross_validation", "excluded", "excluded_why", "ranges")
        } | {"terms": campaign["terms"]},
        "source": source,
        "terms_used": source == "terms",
    }  # fmt: skip


class ValidateRequest(BaseModel):
    """Input of the ``validate`` process (and of ``floclab validate``)."""

    model_config = ConfigDict(extra="forbid")

    models: list[str] = Field(
        default_factory=lambda: list(models.MODELS),
        min_length=1,
        max_length=8,
        description="models: 'paper', 'floclab', 'winterwerp', 'kuprenas' or a stored law id",
    )
    train: list[str] | None = Field(
        None, max_length=100, description="series ids to calibrate on; every other is predicted"
    )
    fit_n_f: bool = Field(False, description="fit n_f with the laws' level")
    fit_bridge: bool = Field(
        False,
        description="fit the laws' bridge (the model flow's shear rate over G, the vortex size "
        "in Kolmogorov lengths) with their level",
    )
    c_to_phi: Literal["volume", "spacing"] = Field(
        "volume", description="the laws' mapping c -> phi (docs/model.md §13.1)"
    )

    @model_validator(mode="after")
    def _known(self) -> ValidateRequest:
        if len(set(self.models)) != len(self.models):
            raise ValueError("models: each model once")
        for m in self.models:
            if not (0 < len(m) <= 64):
                raise ValueError("models: ids of 1 to 64 characters")
        if self.train is not None:
            try:
                load_series(self.train)
            except KeyError as exc:  # a 422 naming the known ones, not a server error
                raise ValueError(f"train: {exc.args[0]}") from None
        return self
