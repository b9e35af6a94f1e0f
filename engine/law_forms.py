"""floclab's own law: the paper's form fitted with the censoring of a finite box.

docs/analysis.md "floclab's law". In a simulation of N particles the mean
floc size N_max = N / N_f,min can only lie between 1 (no aggregation) and
N (everything in one floc): the law's N_max is *censored* at both ends. A
refit that drops the runs at the bounds (engine.laws.refit_law's exclusions)
selects on the dependent variable: over the Table-1 hypercube, where N runs
from 3 to ~440 and the law's N_max from ~1 to ~10^4, the kept runs are those
whose N_max happened to fall inside [1, N], and their exponents flatten
towards 0. Near the cap the count is also coarse: a box whose flocs would
hold more than N/2 particles shows 1 or 2 flocs, whatever the law says.

:func:`censored_power_fit` fits ln N_max = ln A + sum e_k ln x_k + sigma eps
(eps standard normal) by maximum likelihood with censoring (a Tobit model):
a run with N_f,min <= ``cap_flocs`` (default 2: at most two flocs) only says
N_max >= N / cap_flocs, a run with N_f,min >= N (no aggregation) only says
N_max <= 1; every other run contributes its value. The exponents keep
their meaning (the law's N_max is the uncensored one, capped at N when it
is evaluated for a simulation), so the fitted law is a
:class:`floclab.engine.laws.FittedLaw` of the paper's form that predict,
calibrate and the API use unchanged. 95 % intervals: bootstrap over runs.

|b| keeps the paper's treatment (least squares in log space, two St
branches, runs with b = 0 left out): b is not bounded by the box.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy import optimize, special

from . import laws

#: a run with at most this many flocs (window mean) is censored at the cap
CAP_FLOCS = 2.0


def _norm_logcdf(z: np.ndarray) -> np.ndarray:
    return special.log_ndtr(z)


def _neg_loglik(params, X, y, exact, right, left, lo, hi):
    beta, log_sigma = params[:-1], params[-1]
    sigma = math.exp(log_sigma)
    mu = X @ beta
    ll = 0.0
    if exact.any():
        z = (y[exact] - mu[exact]) / sigma
        ll += float(np.sum(-0.5 * z * z - 0.5 * math.log(2 * math.pi) - log_sigma))
    if right.any():  # y* >= hi
        ll += float(np.sum(_norm_logcdf((mu[right] - hi[right]) / sigma)))
    if left.any():  # y* <= lo
        ll += float(np.sum(_norm_logcdf((lo[left] - mu[left]) / sigma)))
    return -ll


def _tobit(X, y, exact, right, left, lo, hi, start=None):
    if start is None:
        idx = exact if exact.sum() > X.shape[1] else np.ones_like(exact)
        beta0 = np.linalg.lstsq(X[idx], y[idx], rcond=None)[0]
        resid = y[idx] - X[idx] @ beta0
        start = np.append(beta0, math.log(max(float(np.std(resid)), 0.05)))
    res = optimize.minimize(
        _neg_loglik,
        start,
        args=(X, y, exact, right, left, lo, hi),
        method="BFGS",
        options={"gtol": 1e-6, "maxiter": 2000},
    )
    return res.x, res


def censored_power_fit(
    cols: dict[str, np.ndarray],
    *,
    cap_flocs: float = CAP_FLOCS,
    n_boot: int = 200,
    rng: np.random.Generator | None = None,
    base: laws.PowerLaw | None = None,
) -> tuple[laws.PowerLaw, dict]:
    """The censored (Tobit) fit of ln N_max on the ln inputs (module docstring).

    ``cols``: engine.laws.records_to_columns of the runs. Returns the
    PowerLaw (prefactor and exponents, bootstrap 95 % intervals, standard
    errors from the inverse Hessian) and a dict with sigma (the scatter of
    ln N_max about the law) and the numbers of exact and censored runs.
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    base = base if base is not None else laws.paper_law().n_max
    N, nmin = cols["N"], cols["n_f_min"]
    logs = {
        "St": np.log(cols["St"]),
        "Co": np.log(cols["Co"]),
        "D": np.log(cols["D"]),
        "phi": np.log(cols["phi"]),
        "rho_s": np.log(cols["rho_s"]),
        "W1": np.log1p(cols["W"]),
    }
    free = [k for k in laws.INPUTS if np.ptp(logs[k]) > 1e-12]
    fixed = [k for k in laws.INPUTS if k not in free]
    offset = np.zeros(N.shape[0])
    for k in fixed:
        offset = offset + base.exponents[k] * logs[k]
    X = np.column_stack([np.ones(N.shape[0])] + [logs[k] for k in free])
    right = nmin <= cap_flocs
    left = (nmin >= N) & ~right
    exact = ~right & ~left
    y = np.log(N / nmin) - offset
    hi = np.log(N / cap_flocs) - offset
    lo = np.zeros_like(y) - offset
    if exact.sum() + right.sum() + left.sum() < X.shape[1] + 2:
        raise ValueError(f"{N.shape[0]} runs cannot determine {X.shape[1]} coefficients")
    params, res = _tobit(X, y, exact, right, left, lo, hi)
    try:
        cov = np.asarray(res.hess_inv)
        se = np.sqrt(np.clip(np.diag(cov), 0, None))
    except (AttributeError, ValueError):
        se = np.full(params.shape, np.nan)
    boots = []
    n = N.shape[0]
    for _ in range(n_boot):
        idx = rng.integers(0, n, n)
        if np.any([np.ptp(X[idx, j]) == 0 for j in range(1, X.shape[1])]):
            continue
        bp, _ = _tobit(X[idx], y[idx], exact[idx], right[idx], left[idx], lo[idx], hi[idx], params)
        boots.append(bp)
    exps = {k: float(base.exponents[k]) for k in fixed}
    exps.update({k: float(params[j + 1]) for j, k in enumerate(free)})
    pref_ci, exp_ci = None, None
    if len(boots) >= 10:
        B = np.array(boots)
        lo_p, hi_p = np.percentile(B, [2.5, 97.5], axis=0)
        pref_ci = [float(np.exp(lo_p[0])), float(np.exp(hi_p[0]))]
        exp_ci = {k: [exps[k], exps[k]] for k in fixed}
        exp_ci.update({k: [float(lo_p[j + 1]), float(hi_p[j + 1])] for j, k in enumerate(free)})
    se_d = {k: 0.0 for k in fixed}
    se_d.update({k: float(se[j + 1]) for j, k in enumerate(free)})
    sigma = float(math.exp(params[-1]))
    law = laws.PowerLaw(
        prefactor=float(np.exp(params[0])),
        exponents={k: exps[k] for k in laws.INPUTS},
        prefactor_ci=pref_ci,
        exponents_ci=exp_ci,
        exponents_se={k: (v if math.isfinite(v) else 0.0) for k, v in se_d.items()},
        fixed=fixed,
        source="refit",
        n_runs=int(n),
        rms_log=sigma,
    )
    info = {
        "method": "censored maximum likelihood (Tobit) in ln N_max",
        "cap_flocs": cap_flocs,
        "sigma_log": sigma,
        "n_exact": int(exact.sum()),
        "n_censored_at_cap": int(right.sum()),
        "n_censored_no_aggregation": int(left.sum()),
        "converged": bool(res.success),
        "n_boot_ok": len(boots),
    }
    return law, info


def soft_cap(log_n_max, log_N, p: float, *, floor: bool = True):
    """ln of the N_max a box of N particles shows for the law's N_max (both in ln).

    The p-norm soft minimum of the law's N_max and N, then the soft maximum
    of that and 1: (N_max^-p + N^-p)^(-1/p), then (x^p + 1)^(1/p). p -> inf
    is the hard cap min(max(N_max, 1), N) of the paper's law; ``log_N`` None
    (an unbounded suspension) applies only the floor.
    """
    m = np.asarray(log_n_max, dtype=float)
    if log_N is not None:
        m = -np.logaddexp(-p * m, -p * np.asarray(log_N, dtype=float)) / p
    if floor:
        m = np.logaddexp(p * m, 0.0) / p
    return m


def _soft_design(cols):
    logs = {
        "St": np.log(cols["St"]),
        "Co": np.log(cols["Co"]),
        "D": np.log(cols["D"]),
        "phi": np.log(cols["phi"]),
        "rho_s": np.log(cols["rho_s"]),
        "W1": np.log1p(cols["W"]),
    }
    return logs


def _soft_fit(X, y, lnN, start):
    def resid(q):
        return soft_cap(X @ q[:-1], lnN, math.exp(q[-1])) - y

    res = optimize.least_squares(resid, start, method="trf", x_scale="jac", max_nfev=2000)
    return res.x, res


def soft_cap_power_fit(
    cols: dict[str, np.ndarray],
    *,
    n_boot: int = 200,
    rng: np.random.Generator | None = None,
    base: laws.PowerLaw | None = None,
) -> tuple[laws.PowerLaw, float, dict]:
    """Fit ln(N / N_f,min) = soft_cap(ln A + sum e_k ln x_k, ln N, p) by least squares.

    Every run counts (none is at an excluded bound: the soft cap describes
    the runs at one floc and those without aggregation). Returns the
    PowerLaw of the law's (uncapped) N_max with bootstrap 95 % intervals,
    the fitted softness p, and a dict (p's interval, rms of ln N_max).
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    base = base if base is not None else laws.paper_law().n_max
    logs = _soft_design(cols)
    N = cols["N"]
    free = [k for k in laws.INPUTS if np.ptp(logs[k]) > 1e-12]
    fixed = [k for k in laws.INPUTS if k not in free]
    n = N.shape[0]
    offset = np.zeros(n)
    for k in fixed:
        offset = offset + base.exponents[k] * logs[k]
    X = np.column_stack([np.ones(n)] + [logs[k] for k in free])
    if n < X.shape[1] + 2:
        raise ValueError(f"{n} runs cannot determine {X.shape[1] + 1} coefficients")
    y = np.log(N / cols["n_f_min"])
    lnN = np.log(N)
    # the offset of held exponents enters inside the cap: fit on y with X beta + offset
    Xo = np.column_stack([X, offset])

    def resid_full(q, X_, y_, lnN_, off_):
        return soft_cap(X_ @ q[:-1] + off_, lnN_, math.exp(q[-1])) - y_

    beta0 = np.linalg.lstsq(X, y - offset, rcond=None)[0]
    start = np.append(beta0, math.log(2.0))
    res = optimize.least_squares(
        resid_full, start, args=(X, y, lnN, offset), method="trf", max_nfev=4000
    )
    q = res.x
    dof = max(n - q.size, 1)
    rms = float(np.sqrt(np.mean(res.fun**2)))
    try:
        cov = (2 * res.cost / dof) * np.linalg.inv(res.jac.T @ res.jac)
        se = np.sqrt(np.clip(np.diag(cov), 0, None))
    except np.linalg.LinAlgError:
        se = np.full(q.shape, np.nan)
    boots = []
    for _ in range(n_boot):
        idx = rng.integers(0, n, n)
        if any(np.ptp(X[idx, j]) == 0 for j in range(1, X.shape[1])):
            continue
        bres = optimize.least_squares(
            resid_full, q, args=(X[idx], y[idx], lnN[idx], offset[idx]), method="trf", max_nfev=400
        )
        boots.append(bres.x)
    del Xo
    exps = {k: float(base.exponents[k]) for k in fixed}
    exps.update({k: float(q[j + 1]) for j, k in enumerate(free)})
    pref_ci, exp_ci, p_ci = None, None, None
    if len(boots) >= 10:
        B = np.array(boots)
        lo_p, hi_p = np.percentile(B, [2.5, 97.5], axis=0)
        pref_ci = [float(np.exp(lo_p[0])), float(np.exp(hi_p[0]))]
        exp_ci = {k: [exps[k], exps[k]] for k in fixed}
        exp_ci.update({k: [float(lo_p[j + 1]), float(hi_p[j + 1])] for j, k in enumerate(free)})
        p_ci = [float(np.exp(lo_p[-1])), float(np.exp(hi_p[-1]))]
    se_d = {k: 0.0 for k in fixed}
    se_d.update(
        {k: float(se[j + 1]) if math.isfinite(se[j + 1]) else 0.0 for j, k in enumerate(free)}
    )
    power = laws.PowerLaw(
        prefactor=float(np.exp(q[0])),
        exponents={k: exps[k] for k in laws.INPUTS},
        prefactor_ci=pref_ci,
        exponents_ci=exp_ci,
        exponents_se={k: se_d[k] for k in laws.INPUTS},
        fixed=fixed,
        source="refit",
        n_runs=int(n),
        rms_log=rms,
    )
    p = float(math.exp(q[-1]))
    return power, p, {"p_ci": p_ci, "rms_log": rms, "n_boot_ok": len(boots), "n_runs": int(n)}


def fit_floclab_law(
    records: Sequence[dict],
    *,
    law_id: str = "floclab",
    description: str = "",
    n_boot: int = 200,
    seed: int = 0,
    cap_flocs: float = CAP_FLOCS,
) -> laws.FittedLaw:
    """floclab's law from per-run records: censored N_max fit, the paper's b fit.

    ``records`` as for engine.laws.refit_law. The b branches, exclusions and
    deviation come from refit_law; N_max is replaced by
    :func:`censored_power_fit` and the deviation recomputed.
    """
    base = laws.refit_law(records, n_boot=n_boot, seed=seed, law_id=law_id, description=description)
    cols = laws.records_to_columns(records)
    rng = np.random.default_rng(seed + 1)
    n_max, info = censored_power_fit(cols, cap_flocs=cap_flocs, n_boot=n_boot, rng=rng)
    notes = list(base.notes) + [
        f"N_max: {info['method']}; runs with N_f,min <= {cap_flocs:g} are censored at "
        f"N / {cap_flocs:g} ({info['n_censored_at_cap']}), runs without aggregation at 1 "
        f"({info['n_censored_no_aggregation']}); {info['n_exact']} exact; scatter of "
        f"ln N_max about the law sigma = {info['sigma_log']:.3f}",
    ]
    law = base.model_copy(
        update={
            "n_max": n_max,
            "description": description or f"floclab's law, fitted on {len(records)} runs",
            "notes": notes,
            "excluded": [e for e in base.excluded if e["fits"] != ["N_max"]],
        }
    )
    law.deviation = laws.law_deviation(law, records)
    return law
