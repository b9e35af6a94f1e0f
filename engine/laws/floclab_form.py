"""floclab's law: a closed form with the model's regimes, and a surrogate that answers in range.

docs/analysis.md "floclab's law". Two parts, fitted on the same runs
(the campaign's and, for the shipped law, the one-at-a-time sweeps'):

* the closed form, for interpretation and extrapolation: the paper's
  product of powers with the cellular flow's two regime changes in it,

      ln N_max = ln A + sum_k e_k ln x_k + s_St (ln St - ln 1/4)+ + s_W (ln(1+W) - ln(1+1/pi))+

  (below St = 1/4 particles are trapped in the cells, above they cross
  them; above W = 1/pi nothing stays in a cell), fitted to every run by
  maximum likelihood with the box's bounds as censored observations
  (a Tobit model: a run that ends in one floc says ln N_max >= ln N, one
  without aggregation ln N_max <= 0; no latent cap), its intervals by a
  bootstrap over design points (a point's seeds resampled together). |b|
  has the same form, by least squares over the runs whose b is usable
  (engine.laws.equilibrium);
* the surrogate (engine.laws.surrogate): a Gaussian process over the design
  points on the closed form's residual, which answers inside the design's
  range, with its predictive interval; outside, the closed form continues
  it from the edge (the surrogate's rule).

Censored runs enter the surrogate as the Tobit model's conditional mean
given their bound (E[ln N_max | ln N_max >= ln N] for a run at one floc),
not as the bound.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from floclab.engine.laws.equilibrium import RunEstimates, design_points, run_estimates
from floclab.engine.laws.evaluation import INPUTS, FittedLaw, PowerLaw, log_inputs, paper_law
from floclab.engine.laws.surrogate import (
    ST_TRAP,
    W_RETAIN,
    Surrogate,
    features,
    fit_gp,
)
from scipy import optimize, special

#: closed-form coefficients, in order (the columns of :func:`form_columns`)
TERMS = ("lnA", *INPUTS, "St>1/4", "W1>1/pi")
#: fewest design points for a surrogate (else the closed form answers everywhere)
MIN_POINTS_FOR_SURROGATE = 30
#: smallest run-level scatter of ln N_max the censored fit may reach
SIGMA_MIN = 1e-3
#: design points needed on each side of a regime change to fit its hinge
MIN_SIDE_POINTS = 10
#: the surrogate's kernel (engine.laws.surrogate.kernel_of_distance): Matern 3/2 held out
#: 3 points more of the campaign's runs within +-30 % than the RBF, and 3 more of |b|
#: (docs/analysis.md "floclab's law: choices measured")
SURROGATE_KERNEL = "matern32"


def logs_of(inputs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """ln-inputs (engine.laws.INPUTS keys) of raw St, Co, D, phi, rho_s, W
    (a columns dict; :func:`~floclab.engine.laws.evaluation.log_inputs`, validated)."""
    return log_inputs(*(inputs[k] for k in ("St", "Co", "D", "phi", "rho_s", "W")))


def form_columns(logs: dict[str, np.ndarray]) -> np.ndarray:
    """Design matrix of the closed form: 1, ln-inputs, the two regime hinges."""
    cols = [np.asarray(logs[k], dtype=float) for k in INPUTS]
    n = cols[0].shape[0]
    return np.column_stack(
        [np.ones(n)]
        + cols
        + [
            np.maximum(cols[0] - math.log(ST_TRAP), 0.0),
            np.maximum(cols[5] - math.log1p(W_RETAIN), 0.0),
        ]
    )


def _free_columns(X: np.ndarray, point: np.ndarray | None = None) -> np.ndarray:
    """Columns that vary over the rows (the constant one always kept); a regime hinge only
    when at least MIN_SIDE_POINTS design points lie on each side of its knee (else its
    slope is held at 0: that regime is not sampled, and the hinge would only trade
    slope with its input's column)."""
    free = np.ptp(X, axis=0) > 1e-12
    free[0] = True
    ids = np.arange(X.shape[0]) if point is None else point
    for j in (7, 8):
        beyond = np.unique(ids[X[:, j] > 0]).size
        below = np.unique(ids[X[:, j] <= 0]).size
        if min(beyond, below) < MIN_SIDE_POINTS:
            free[j] = False
    return free


def tobit_fit(
    X: np.ndarray, y: np.ndarray, censor: np.ndarray, log_N: np.ndarray, start=None
) -> tuple[np.ndarray, float]:
    """Maximum likelihood of y = X beta + sigma eps with censored rows.

    censor +1: y* >= log_N (one floc); -1: y* <= 0 (no aggregation); 0: y
    observed. Returns (beta, sigma).
    """
    obs, up, down = censor == 0, censor == 1, censor == -1
    if start is None:
        rows = obs if obs.sum() >= X.shape[1] else np.ones(obs.shape, dtype=bool)
        start = np.linalg.lstsq(X[rows], y[rows], rcond=None)[0]
        r = y[rows] - X[rows] @ start
        start = np.append(start, math.log(max(float(r.std()), 0.05)))

    def nll(q):
        beta, ls = q[:-1], q[-1]
        s = math.exp(ls)
        mu = X @ beta
        z = (y[obs] - mu[obs]) / s
        total = 0.5 * float(z @ z) + obs.sum() * ls
        grad_mu = np.zeros_like(mu)
        grad_mu[obs] = -z / s
        g_ls = obs.sum() - float(z @ z)
        if up.any():  # P(y* >= log N) = Phi((mu - log N) / s)
            a = (mu[up] - log_N[up]) / s
            total -= float(special.log_ndtr(a).sum())
            lam = np.exp(-0.5 * a * a - special.log_ndtr(a)) / math.sqrt(2 * math.pi)
            grad_mu[up] = -lam / s
            g_ls += float((lam * a).sum())
        if down.any():  # P(y* <= 0) = Phi(-mu / s)
            a = -mu[down] / s
            total -= float(special.log_ndtr(a).sum())
            lam = np.exp(-0.5 * a * a - special.log_ndtr(a)) / math.sqrt(2 * math.pi)
            grad_mu[down] = lam / s
            g_ls += float((lam * a).sum())
        return total, np.append(X.T @ grad_mu, g_ls)

    # sigma bounded below: a fit through every point (as many runs as coefficients + 1)
    # would otherwise drive it to 0
    bounds = [(None, None)] * (len(start) - 1) + [(math.log(SIGMA_MIN), None)]
    start = np.asarray(start, dtype=float).copy()
    start[-1] = max(start[-1], math.log(SIGMA_MIN))
    res = optimize.minimize(
        nll, start, jac=True, method="L-BFGS-B", bounds=bounds, options={"maxiter": 500}
    )
    return res.x[:-1], float(math.exp(res.x[-1]))


def tobit_impute(mu, sigma, censor, log_N) -> np.ndarray:
    """Conditional mean of a censored row given its bound (observed rows: nan)."""
    out = np.full(mu.shape, np.nan)
    up, down = censor == 1, censor == -1
    a = (log_N[up] - mu[up]) / sigma
    out[up] = mu[up] + sigma * np.exp(-0.5 * a * a - special.log_ndtr(-a)) / math.sqrt(2 * math.pi)
    a = -mu[down] / sigma
    out[down] = mu[down] - sigma * np.exp(-0.5 * a * a - special.log_ndtr(a)) / math.sqrt(
        2 * math.pi
    )
    return out


def _power_law(beta, free, boots, *, n_runs, rms, base: PowerLaw) -> PowerLaw:
    """The PowerLaw (with hinges) of closed-form coefficients (held ones: the paper's / 0)."""
    exps = {k: float(beta[1 + j]) for j, k in enumerate(INPUTS)}
    fixed = [k for j, k in enumerate(INPUTS) if not free[1 + j]]
    hinge_slopes = {"St": float(beta[7]), "W1": float(beta[8])}
    exp_ci = hinge_ci = pref_ci = None
    if boots is not None and len(boots) >= 10:
        lo, hi = np.percentile(np.asarray(boots), [2.5, 97.5], axis=0)
        pref_ci = [float(np.exp(lo[0])), float(np.exp(hi[0]))]
        exp_ci = {k: [float(lo[1 + j]), float(hi[1 + j])] for j, k in enumerate(INPUTS)}
        hinge_ci = {"St": [float(lo[7]), float(hi[7])], "W1": [float(lo[8]), float(hi[8])]}
    return PowerLaw(
        prefactor=float(np.exp(beta[0])),
        exponents=exps,
        prefactor_ci=pref_ci,
        exponents_ci=exp_ci,
        fixed=fixed,
        source="refit",
        n_runs=int(n_runs),
        rms_log=float(rms),
        hinges={
            "St": {"at": ST_TRAP, "slope": hinge_slopes["St"]},
            "W1": {"at": 1.0 + W_RETAIN, "slope": hinge_slopes["W1"]},
        },
        hinges_ci=hinge_ci,
    )


def _full_beta(beta_free, free, base: PowerLaw, X: np.ndarray) -> np.ndarray:
    """Coefficients of every term: held exponents at the base law's, absent hinges at 0."""
    out = np.zeros(len(TERMS))
    out[free] = beta_free
    for j, k in enumerate(INPUTS):
        if not free[1 + j]:
            out[1 + j] = base.exponents[k]
    return out


def _offset(X, free, base: PowerLaw) -> np.ndarray:
    off = np.zeros(X.shape[0])
    for j, k in enumerate(INPUTS):
        if not free[1 + j]:
            off += base.exponents[k] * X[:, 1 + j]
    return off


def fit_closed_forms(
    runs: RunEstimates, *, n_boot: int = 200, rng: np.random.Generator | None = None
) -> dict:
    """The closed forms of N_max (Tobit over every run) and |b| (least squares), with
    bootstrap samples over design points. Returns {n_max, b (PowerLaw), sigma, sigma_b,
    boot_n, boot_b (lists of full coefficient vectors), mu (per-run closed-form ln N_max)}."""
    rng = rng if rng is not None else np.random.default_rng(0)
    base = paper_law()
    X = form_columns(logs_of(runs.inputs))
    y = runs.log_n_max
    logN = np.log(runs.N)
    free = _free_columns(X, runs.point)
    Xf = X[:, free]
    off_n = _offset(X, free, base.n_max)
    if Xf.shape[0] < Xf.shape[1] + 1:
        raise ValueError(
            f"{Xf.shape[0]} runs cannot determine the closed form's {Xf.shape[1]} coefficients"
        )
    beta, sigma = tobit_fit(Xf, y - off_n, runs.censor, logN - off_n)
    beta_n = _full_beta(beta, free, base.n_max, X)
    ok_b = runs.b_ok
    fb = _free_columns(X[ok_b], runs.point[ok_b]) if ok_b.sum() > 0 else free
    off_b = _offset(X, fb, base.b_low)
    yb = np.log(np.where(ok_b, -runs.b, 1.0))
    # too few usable b: the paper's two branches stay (said in the law's notes)
    fit_b = bool(ok_b.sum() >= fb.sum() + 1)
    if fit_b:
        coef_b = np.linalg.lstsq(X[ok_b][:, fb], (yb - off_b)[ok_b], rcond=None)[0]
        beta_b = _full_beta(coef_b, fb, base.b_low, X)
        sigma_b = float((yb[ok_b] - X[ok_b] @ beta_b).std())
    else:
        beta_b, sigma_b = np.zeros(len(TERMS)), float("nan")
    boot_n, boot_b = [], []
    P = runs.n_points
    rows_of = [np.flatnonzero(runs.point == j) for j in range(P)]
    for _ in range(n_boot):
        pick = rng.integers(0, P, P)
        idx = np.concatenate([rows_of[j] for j in pick])
        # a coefficient the resample cannot determine (an input constant over it, a
        # regime without points) is held at the full fit's value
        bb = _refit_held(
            X[idx],
            (y - off_n)[idx],
            free,
            beta_n,
            runs.point[idx],
            censor=runs.censor[idx],
            log_N=(logN - off_n)[idx],
        )
        if bb is not None:
            boot_n.append(bb.tolist())
        ib = idx[ok_b[idx]]
        if fit_b and ib.size:
            cb = _refit_held(X[ib], (yb - off_b)[ib], fb, beta_b, runs.point[ib])
            if cb is not None:
                boot_b.append(cb.tolist())
    mu = X @ beta_n
    obs = runs.censor == 0
    rms = float(np.sqrt(np.mean((y[obs] - mu[obs]) ** 2))) if obs.any() else float("nan")
    return {
        "n_max": _power_law(beta_n, free, boot_n, n_runs=len(y), rms=rms, base=base.n_max),
        "b": _power_law(beta_b, fb, boot_b, n_runs=int(ok_b.sum()), rms=sigma_b, base=base.b_low)
        if fit_b
        else None,
        "n_b_runs": int(ok_b.sum()),
        "sigma": sigma,
        "sigma_b": sigma_b,
        "boot_n": boot_n,
        "boot_b": boot_b,
        "mu": mu,
        "held": [TERMS[j] for j in range(len(TERMS)) if not free[j]],
    }


def _refit_held(X, y, free, beta_full, point, *, censor=None, log_N=None):
    """Refit the coefficients ``free`` that the rows determine, the others held at
    ``beta_full`` (full coefficient vector; y already net of held inputs' offsets).
    Tobit when ``censor`` is given, else least squares; None when too few rows."""
    here = free & _free_columns(X, point)
    held = free & ~here
    off = X[:, held] @ beta_full[held]
    Xh = X[:, here]
    if X.shape[0] < Xh.shape[1] + 1:
        return None
    out = beta_full.copy()
    if censor is not None:
        b, _ = tobit_fit(Xh, y - off, censor, log_N - off)
    else:
        b = np.linalg.lstsq(Xh, y - off, rcond=None)[0]
    out[here] = b
    return out


def fit_surrogate(
    runs: RunEstimates, forms: dict, *, hyper: dict | None = None, seed: int = 0
) -> Surrogate:
    """The GP surrogate on the closed forms' residuals over the design points."""
    mu, sigma = forms["mu"], forms["sigma"]
    imputed = tobit_impute(mu, sigma, runs.censor, np.log(runs.N))
    log_n = np.where(runs.censor == 0, runs.log_n_max, imputed)
    pts = design_points(runs, n_f_est=runs.N / np.exp(log_n))
    logs = logs_of(pts.inputs)
    F = features(logs)
    cf_n = forms["n_max"].log_value(logs)
    # seed-to-seed sd of one run about its point's mean (uncensored runs of points with >1 seed)
    dev = []
    for j in range(pts.N.shape[0]):
        m = (runs.point == j) & (runs.censor == 0)
        if m.sum() > 1:
            dev.append(runs.log_n_max[m] - runs.log_n_max[m].mean())
            dev[-1] *= math.sqrt(m.sum() / (m.sum() - 1))
    run_sd = float(np.sqrt(np.mean(np.concatenate(dev) ** 2))) if dev else float(sigma)
    # a point's mean of n seeds is known to run_sd^2 / n: the process's known noise
    gp_n = fit_gp(
        F,
        pts.log_n_max - cf_n,
        hyper=(hyper or {}).get("n_max"),
        seed=seed,
        kernel=SURROGATE_KERNEL,
        point_var=run_sd**2 / pts.n_runs,
    )
    has_b = np.isfinite(pts.log_b)
    gp_b, run_sd_b = None, None
    if forms["b"] is not None and has_b.sum() >= 10:
        lb = {k: v[has_b] for k, v in logs.items()}
        cf_b = forms["b"].log_value(lb)
        devb = []
        n_b = np.zeros(pts.N.shape[0], dtype=int)
        for jb in np.flatnonzero(has_b):
            m = (runs.point == jb) & runs.b_ok
            n_b[jb] = int(m.sum())
            if m.sum() > 1:
                lb_j = np.log(-runs.b[m])
                devb.append((lb_j - lb_j.mean()) * math.sqrt(m.sum() / (m.sum() - 1)))
        run_sd_b = float(np.sqrt(np.mean(np.concatenate(devb) ** 2))) if devb else None
        gp_b = fit_gp(
            F[has_b],
            pts.log_b[has_b] - cf_b,
            hyper=(hyper or {}).get("b"),
            seed=seed,
            kernel=SURROGATE_KERNEL,
            point_var=None if run_sd_b is None else run_sd_b**2 / n_b[has_b],
        )
    span = {k: [float(v.min()), float(v.max())] for k, v in pts.inputs.items()}
    d_nn = _nn_median(gp_n)
    return Surrogate(
        range=span,
        n_max_form=forms["n_max"],
        b_form=forms["b"] if gp_b is not None else None,
        n_max=gp_n,
        b=gp_b,
        n_max_boot=forms["boot_n"],
        b_boot=forms["boot_b"],
        run_sd_n_max=run_sd,
        run_sd_b=run_sd_b,
        design_nn_median=d_nn,
        n_points=int(pts.N.shape[0]),
    )


def _nn_median(gp) -> float:
    Z = np.asarray(gp.train_x) / np.asarray(gp.length_scales)
    d2 = ((Z[:, None, :] - Z[None, :, :]) ** 2).sum(-1)
    np.fill_diagonal(d2, np.inf)
    return float(np.median(np.sqrt(d2.min(1))))


def hyperparameters(law: FittedLaw) -> dict | None:
    """The surrogate's hyperparameters (to refit with them held, e.g. in cross-validation)."""
    s = law.surrogate
    if s is None:
        return None
    out = {}
    for name in ("n_max", "b"):
        gp = getattr(s, name)
        if gp is not None:
            out[name] = {
                "amplitude": gp.amplitude,
                "length_scales": list(gp.length_scales),
                "noise": gp.noise,
                "kernel": gp.kernel,
            }
    return out


def fit_floclab_law(
    records: Sequence[dict],
    *,
    oat_records: Sequence[dict] | None = None,
    law_id: str = "floclab",
    description: str = "",
    n_boot: int = 200,
    seed: int = 0,
    correct: bool = True,
    surrogate: bool | str = "auto",
    hyper: dict | None = None,
) -> FittedLaw:
    """floclab's law from per-run records (module doc).

    ``records``: the campaign's runs (engine.campaign.read_records_csv rows,
    or the ``record`` of run summaries); ``oat_records``: further runs fitted
    with them (the shipped law: the one-at-a-time sweeps). ``correct``: use
    each unsettled run's fit asymptote (engine.laws.equilibrium). The
    surrogate is fitted when there are at least MIN_POINTS_FOR_SURROGATE
    design points (``surrogate=True`` insists, False omits it); ``hyper``
    holds its hyperparameters (:func:`hyperparameters` of a fitted law).
    """
    if n_boot < 0:
        raise ValueError(f"n_boot must be >= 0, got {n_boot}")
    every = list(records) + list(oat_records or [])
    runs = run_estimates(every, correct=correct)
    rng = np.random.default_rng(seed)
    forms = fit_closed_forms(runs, n_boot=n_boot, rng=rng)
    use_surrogate = (
        runs.n_points >= MIN_POINTS_FOR_SURROGATE if surrogate == "auto" else bool(surrogate)
    )
    sur = fit_surrogate(runs, forms, hyper=hyper, seed=seed) if use_surrogate else None
    n_sources = {s: int((runs.source == s).sum()) for s in ("asymptote-field", "fit-asymptote")}
    excluded = [
        {"index": i, "fits": ["b"], "reason": reason}
        for i, reason in enumerate(runs.b_reason)
        if reason is not None
    ]
    notes = [
        f"N_max: closed form by maximum likelihood over {len(every)} runs "
        f"({int((runs.censor == 1).sum())} at one floc and {int((runs.censor == -1).sum())} "
        f"without aggregation as censored observations), sigma = {forms['sigma']:.3f}",
        f"equilibrium estimates: {n_sources['fit-asymptote']} unsettled runs corrected to their "
        f"fit's asymptote at its b, {n_sources['asymptote-field']} unsettled runs at their "
        f"record's free-fit asymptote ({int(runs.capped.sum())} of all runs capped)"
        if correct
        else "equilibrium estimates: window means, uncorrected",
        f"|b|: least squares over {int(runs.b_ok.sum())} runs ({len(excluded)} excluded, "
        "reasons listed)"
        if forms["b"] is not None
        else f"|b|: the paper's two branches kept ({forms['n_b_runs']} usable runs are too few)",
    ]
    if forms["held"]:
        notes.append(f"held (constant over the runs): {', '.join(forms['held'])}")
    if sur is not None:
        notes.append(
            f"surrogate: Gaussian process over {sur.n_points} design points answers inside "
            "the design's range; outside, " + sur.rule.split("outside: ")[1]
        )
    law = FittedLaw(
        id=law_id,
        description=description or f"floclab's law, fitted on {len(every)} runs",
        n_max=forms["n_max"],
        b_low=forms["b"] or paper_law().b_low,
        b_high=forms["b"] or paper_law().b_high,
        n_records=len(every),
        excluded=excluded,
        notes=notes,
        surrogate=sur,
    )
    from floclab.engine.laws.refit import law_deviation

    law.deviation = law_deviation(law, every)
    return law
