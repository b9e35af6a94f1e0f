"""How well floclab's law holds on runs it was not fitted on (issue 22's targets).

docs/analysis.md "floclab's law: how far to trust it". Every figure compares,
run by run, the law's N_max for the run's box (its ln N_max clipped to
[0, ln N]: the box's bounds are censored, not predicted) with the run's
equilibrium estimate (engine.laws.equilibrium: the fit's asymptote for an
unsettled run, N or 1 for a censored one), as the share within +-30 % and
the rms of ln N_max, overall and in each region:

* St < 1/4 and >= 1/4 (trapped in the cells, or crossing them);
* W < 1/pi and >= 1/pi (retained in a cell, or not);
* N < 10, 10 <= N < 50, N >= 50 (particles in the box).

:func:`validate` gives: the cross-validated figures (folds by campaign design
point: a point's seeds held out together, the one-at-a-time runs always in
training as for the shipped law), the in-sample ones, the seed-to-seed
ceiling (each run against the mean N_f,min of its point's other seeds), |b|
within +-30 %, the one-at-a-time runs (in sample, each sweep point held out
in turn, and with no one-at-a-time run in training), the paper case, the
local exponents there beside the one-at-a-time ones (engine.laws.sweeps), and the
leave-region-out tests (trained without St >= 1, without W <= 0.3, without
phi > 0.03, each predicting what was left out).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from floclab.engine.laws.equilibrium import RunEstimates, run_estimates
from floclab.engine.laws.evaluation import INPUTS, FittedLaw
from floclab.engine.laws.floclab_form import fit_floclab_law, hyperparameters, logs_of
from floclab.engine.laws.refit import DEVIATION_BAND
from floclab.engine.laws.sweeps import (
    PAPER_CASE,
    local_exponents,
    sweep_differences,
    sweep_exponents,
)

#: the issue's targets (share within +-30 %)
TARGET_OVERALL = 0.85
TARGET_REGION = 0.80
TARGET_OAT = 0.90
TARGET_PAPER_CASE = 0.15
TARGET_B = 0.75


REGIONS: dict[str, Callable[[dict[str, np.ndarray], np.ndarray], np.ndarray]] = {
    "all": lambda x, N: np.ones(N.shape, dtype=bool),
    "St < 1/4": lambda x, N: x["St"] < 0.25,
    "St >= 1/4": lambda x, N: x["St"] >= 0.25,
    "W < 1/pi": lambda x, N: x["W"] < 1 / math.pi,
    "W >= 1/pi": lambda x, N: x["W"] >= 1 / math.pi,
    "N < 10": lambda x, N: N < 10,
    "10 <= N < 50": lambda x, N: (N >= 10) & (N < 50),
    "N >= 50": lambda x, N: N >= 50,
}

#: regions left out of training in the leave-region-out tests
LEAVE_OUT: dict[str, Callable[[dict[str, np.ndarray]], np.ndarray]] = {
    "St >= 1": lambda x: x["St"] >= 1.0,
    "W <= 0.3": lambda x: x["W"] <= 0.3,
    "phi > 0.03": lambda x: x["phi"] > 0.03,
}


def box_log_n_max(law: FittedLaw, inputs: dict[str, np.ndarray], N: np.ndarray) -> np.ndarray:
    """The law's ln N_max for boxes of N particles: clipped to [0, ln N] (censored bounds)."""
    logs = logs_of(inputs)
    if law.surrogate is not None:
        raw = law.surrogate.log_n_max(logs)
    else:
        raw = law.n_max.log_value(logs)
    return np.clip(raw, 0.0, np.log(N))


def log_b(law: FittedLaw, inputs: dict[str, np.ndarray]) -> np.ndarray:
    logs = logs_of(inputs)
    if law.surrogate is not None and law.surrogate.b is not None:
        return law.surrogate.log_b(logs)
    return law.b_low.log_value(logs)


def figures(pred_log, obs_log, inputs, N, mask=None) -> dict[str, dict[str, Any]]:
    """Share within +-30 % and rms of ln N_max, overall and per region."""
    ratio = np.exp(pred_log - obs_log)
    ok = np.abs(ratio - 1.0) <= DEVIATION_BAND + 1e-12
    err = pred_log - obs_log
    sel = np.ones(N.shape, dtype=bool) if mask is None else mask
    out = {}
    for name, region in REGIONS.items():
        m = region(inputs, N) & sel
        n = int(m.sum())
        out[name] = {
            "n_runs": n,
            "share_within_30pct": float(ok[m].mean()) if n else None,
            "rms_log": float(np.sqrt(np.mean(err[m] ** 2))) if n else None,
        }
    return out


def b_figures(pred_log_b, runs: RunEstimates, mask=None) -> dict[str, Any]:
    m = runs.b_ok & (np.ones(runs.N.shape, dtype=bool) if mask is None else mask)
    obs = np.log(-np.where(m, runs.b, -1.0))
    err = (pred_log_b - obs)[m]
    return {
        "n_runs": int(m.sum()),
        "share_within_30pct": float(np.mean(np.abs(np.exp(err) - 1) <= DEVIATION_BAND))
        if m.any()
        else None,
        "rms_log": float(np.sqrt(np.mean(err**2))) if m.any() else None,
    }


def noise_ceiling(runs: RunEstimates, mask=None) -> dict[str, dict[str, Any]]:
    """Each run against the mean N_f of its point's other seeds: what seed noise allows."""
    pred = np.full(runs.N.shape, np.nan)
    for j in range(runs.n_points):
        idx = np.flatnonzero(runs.point == j)
        if idx.size < 2:
            continue
        total = runs.n_f_eq[idx].sum()
        others = (total - runs.n_f_eq[idx]) / (idx.size - 1)
        pred[idx] = np.log(runs.N[idx] / others)
    have = np.isfinite(pred) & (np.ones(runs.N.shape, dtype=bool) if mask is None else mask)
    return figures(np.where(have, pred, 0.0), runs.log_n_max, runs.inputs, runs.N, have)


def perfect_model_ceiling(runs: RunEstimates) -> dict[str, dict[str, Any]]:
    """What a model that knew each point's true mean would score: each run's deviation
    from its point's mean, scaled by sqrt(n / (n - 1)) (the deviation from the true
    mean has that much more spread than from the sample mean), judged as above. The
    design's size cannot lift a region above this; only less seed scatter can."""
    pred = np.full(runs.N.shape, np.nan)
    for j in range(runs.n_points):
        idx = np.flatnonzero(runs.point == j)
        if idx.size < 2:
            continue
        y = runs.log_n_max[idx]
        pred[idx] = y - (y - y.mean()) * math.sqrt(idx.size / (idx.size - 1))
    have = np.isfinite(pred)
    return figures(np.where(have, pred, 0.0), runs.log_n_max, runs.inputs, runs.N, have)


def _subset(records: Sequence[dict], keep: np.ndarray) -> list[dict]:
    return [r for r, k in zip(records, keep) if k]


def cross_validate(
    records: Sequence[dict],
    oat_records: Sequence[dict] = (),
    *,
    folds: int = 5,
    seed: int = 0,
    hyper: dict | None = None,
    correct: bool = True,
) -> dict[str, np.ndarray]:
    """Held-out ln N_max (box) and ln|b| of every campaign run, folds by design point."""
    runs = run_estimates(records, correct=correct)
    rng = np.random.default_rng(seed)
    perm = rng.permutation(runs.n_points)
    fold_of_point = np.empty(runs.n_points, dtype=int)
    fold_of_point[perm] = np.arange(runs.n_points) % folds
    fold = fold_of_point[runs.point]
    pred_n = np.empty(runs.N.shape)
    pred_b = np.empty(runs.N.shape)
    for f in range(folds):
        test = fold == f
        law = fit_floclab_law(
            _subset(records, ~test),
            oat_records=oat_records,
            n_boot=0,
            seed=seed,
            correct=correct,
            hyper=hyper,
        )
        x = {k: v[test] for k, v in runs.inputs.items()}
        pred_n[test] = box_log_n_max(law, x, runs.N[test])
        pred_b[test] = log_b(law, x)
    return {"log_n_max": pred_n, "log_b": pred_b, "fold": fold}


def _paper_case_mask(runs: RunEstimates) -> np.ndarray:
    x = runs.inputs
    m = np.isclose(x["W"], 0.0) & (runs.N == 50)
    for k, v in PAPER_CASE.items():
        m &= np.isclose(x[k], v, rtol=1e-6)
    return m


def oat_figures(
    law: FittedLaw,
    records: Sequence[dict],
    oat_records: Sequence[dict],
    *,
    hyper: dict | None = None,
    correct: bool = True,
    seed: int = 0,
) -> dict[str, Any]:
    """The one-at-a-time runs: in sample, each sweep point held out, none in training;
    the paper case; local exponents there against the sweeps' intervals."""
    from floclab.engine.campaign.design import oat_exponents

    runs = run_estimates(oat_records, correct=correct)
    obs = runs.log_n_max
    out: dict[str, Any] = {}
    out["in_sample"] = figures(box_log_n_max(law, runs.inputs, runs.N), obs, runs.inputs, runs.N)
    no_oat = fit_floclab_law(records, n_boot=0, seed=seed, correct=correct, hyper=hyper)
    out["without_oat_in_training"] = figures(
        box_log_n_max(no_oat, runs.inputs, runs.N), obs, runs.inputs, runs.N
    )
    held = np.empty(runs.N.shape)
    for j in range(runs.n_points):
        test = runs.point == j
        fold_law = fit_floclab_law(
            records,
            oat_records=_subset(oat_records, ~test),
            n_boot=0,
            seed=seed,
            correct=correct,
            hyper=hyper,
        )
        x = {k: v[test] for k, v in runs.inputs.items()}
        held[test] = box_log_n_max(fold_law, x, runs.N[test])
        if _paper_case_mask(runs)[test].all():
            paper_held_law = fold_law
    out["held_out"] = figures(held, obs, runs.inputs, runs.N)
    case = _paper_case_mask(runs)
    if case.any():
        sim = float(math.log(50.0 / runs.n_f_eq[case].mean()))
        x = {k: v[case][:1] for k, v in runs.inputs.items()}
        ins = float(box_log_n_max(law, x, runs.N[case][:1])[0])
        ho = float(box_log_n_max(paper_held_law, x, runs.N[case][:1])[0])
        out["paper_case"] = {
            "simulated_N_max": math.exp(sim),
            "simulated_N_f_min": float(runs.n_f_eq[case].mean()),
            "in_sample": {"N_max": math.exp(ins), "deviation": math.exp(ins - sim) - 1},
            "held_out": {"N_max": math.exp(ho), "deviation": math.exp(ho - sim) - 1},
            "target": TARGET_PAPER_CASE,
        }
        point = {k: float(runs.inputs[k][case][0]) for k in ("St", "Co", "D", "phi", "rho_s", "W")}
        ex = oat_exponents(oat_records, n_boot=500, seed=seed)["N_max"]
        local = local_exponents(law, point)
        sweep = sweep_exponents(law, oat_records)
        rows = {}
        for k in INPUTS:
            ci = ex[k]["ci"]
            s_k = sweep[k]
            rows[k] = {
                "law_local": local[k],
                "law_along_sweep": s_k,
                "one_at_a_time": ex[k]["value"],
                "ci": ci,
                "inside": None if ci is None else bool(ci[0] <= local[k] <= ci[1]),
                "sweep_inside": None if ci is None or s_k is None else bool(ci[0] <= s_k <= ci[1]),
            }
        out["local_exponents"] = rows
        out["local_differences"] = sweep_differences(law, oat_records, seed=seed)
    return out


def leave_region_out(
    records: Sequence[dict],
    oat_records: Sequence[dict] = (),
    *,
    hyper: dict | None = None,
    correct: bool = True,
    seed: int = 0,
) -> dict[str, Any]:
    """Train without a region (campaign and one-at-a-time runs), predict what was left out."""
    every = list(records) + list(oat_records)
    runs = run_estimates(every, correct=correct)
    out = {}
    for name, region in LEAVE_OUT.items():
        left = region(runs.inputs)
        law = fit_floclab_law(
            _subset(every, ~left), n_boot=0, seed=seed, correct=correct, hyper=hyper
        )
        x = {k: v[left] for k, v in runs.inputs.items()}
        pred = box_log_n_max(law, x, runs.N[left])
        fig = figures(pred, runs.log_n_max[left], x, runs.N[left])
        pb = log_b(law, x)
        sub = RunEstimates(
            inputs=x,
            N=runs.N[left],
            n_f_window=runs.n_f_window[left],
            n_f_eq=runs.n_f_eq[left],
            source=runs.source[left],
            censor=runs.censor[left],
            b=runs.b[left],
            b_ok=runs.b_ok[left],
            b_reason=[r for r, k in zip(runs.b_reason, left) if k],
            point=runs.point[left],
            settled=runs.settled[left],
            capped=runs.capped[left],
        )
        out[name] = {
            "n_left_out": int(left.sum()),
            "N_max": fig["all"],
            "regions": fig,
            "b": b_figures(pb, sub),
        }
    return out


def validate(
    law: FittedLaw,
    records: Sequence[dict],
    oat_records: Sequence[dict] = (),
    *,
    folds: int = 5,
    seed: int = 0,
    refit_hyper: bool = False,
    correct: bool = True,
) -> dict[str, Any]:
    """Every figure of the module doc, JSON-safe, with the targets and whether each is met.

    ``law``: the law fitted on ``records`` + ``oat_records`` (the shipped
    one). The held-out fits hold its surrogate's hyperparameters unless
    ``refit_hyper`` (slower: each fold maximises its own likelihood).
    """
    hyper = None if refit_hyper else hyperparameters(law)
    runs = run_estimates(records, correct=correct)
    cv = cross_validate(records, oat_records, folds=folds, seed=seed, hyper=hyper, correct=correct)
    cv_n = figures(cv["log_n_max"], runs.log_n_max, runs.inputs, runs.N)
    ins = box_log_n_max(law, runs.inputs, runs.N)
    report: dict[str, Any] = {
        "folds": folds,
        "hyperparameters": "refitted in each fold" if refit_hyper else "held at the law's",
        "equilibrium": "fit asymptote of unsettled runs" if correct else "window means",
        "cross_validated": {"N_max": cv_n, "b": b_figures(cv["log_b"], runs)},
        "in_sample": {
            "N_max": figures(ins, runs.log_n_max, runs.inputs, runs.N),
            "b": b_figures(log_b(law, runs.inputs), runs),
        },
        "noise_ceiling": noise_ceiling(runs),
        "perfect_model_ceiling": perfect_model_ceiling(runs),
    }
    if oat_records:
        report["one_at_a_time"] = oat_figures(
            law, records, oat_records, hyper=hyper, correct=correct, seed=seed
        )
    report["leave_region_out"] = leave_region_out(
        records, oat_records, hyper=hyper, correct=correct, seed=seed
    )
    report["targets"] = targets_met(report)
    return report


def targets_met(report: dict[str, Any]) -> dict[str, Any]:
    """Each of the issue's targets: the figure and whether it is met."""
    cv = report["cross_validated"]["N_max"]
    out: dict[str, Any] = {
        "cv_overall": {
            "value": cv["all"]["share_within_30pct"],
            "target": TARGET_OVERALL,
        },
        "cv_b": {
            "value": report["cross_validated"]["b"]["share_within_30pct"],
            "target": TARGET_B,
        },
    }
    for name in REGIONS:
        if name != "all":
            out[f"cv {name}"] = {"value": cv[name]["share_within_30pct"], "target": TARGET_REGION}
    oat = report.get("one_at_a_time")
    if oat:
        out["oat_held_out"] = {
            "value": oat["held_out"]["all"]["share_within_30pct"],
            "target": TARGET_OAT,
        }
        if "paper_case" in oat:
            dev = oat["paper_case"]["held_out"]["deviation"]
            out["paper_case_held_out"] = {
                "value": abs(dev),
                "target": TARGET_PAPER_CASE,
                "met": abs(dev) <= TARGET_PAPER_CASE,
            }
            for key, label in (("inside", "local"), ("sweep_inside", "along_sweep")):
                inside = [r[key] for r in oat["local_exponents"].values() if r[key] is not None]
                out[f"exponents_{label}_inside_oat_ci"] = {
                    "value": f"{sum(inside)} of {len(inside)}",
                    "met": all(inside),
                }
            if "local_differences" in oat:
                inside = [r["inside"] for r in oat["local_differences"].values()]
                out["local_differences_inside_sweeps_ci"] = {
                    "value": f"{sum(inside)} of {len(inside)}",
                    "met": all(inside),
                }
    for item in out.values():
        if "met" not in item:
            item["met"] = item["value"] is not None and item["value"] >= item["target"]
    return out
