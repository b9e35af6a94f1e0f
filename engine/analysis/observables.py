"""Observables of runs: the N_f(t) fit, floc size distributions, seed ensembles.

docs/model.md §8 and docs/analysis.md "N_f(t) fit". All times are model time
(L/U0), counts are dimensionless.

Equilibrium window. N_f,min is the mean of N_f over the run's last three
quarters, t_end/4 <= t <= t_end, whatever its length (50..200 at t_end = 200;
100..400 for a run continued to 400): the window follows the run, so a run
that goes on longer estimates its equilibrium from a later, better settled
part of itself. The floc size distribution uses the same window.

Exponential fit. N_f(t) = (N_f,int - N_f,min) e^(b t) + N_f,min with
N_f,int = N_f(0) (the initial count) and N_f,min the window mean, as docs/model.md §8
defines them; b is then found by bounded least squares (scipy
least_squares, trust-region reflective, b <= 0) over every frame of the run.
``mode='free'`` instead fits all three (N_f,int in [N_f,min, N],
N_f,min in [1, N], b <= 0), starting from the §8 values. When
N_f,int == N_f,min nothing decays and b is reported as 0. Every fit also
reports the free fit's asymptote (``n_f_asymptote`` and its standard error)
beside the window mean: the equilibrium the run's own decay extrapolates to.

Settled or not (:func:`settling`). A run is settled when the trend left in
its window is small against the run's own fluctuation or against its size:

    trend = max(N_f,min - N_f,asymptote,  mean(first half of the window)
                                          - mean(second half))
    settled  <=>  trend <= max(SETTLE_REL * N_f,min, SETTLE_Z * se)

se is the standard error of the window mean: the fluctuation of N_f about
the free fit with its integrated autocorrelation time (:func:`correlated_se`). Why: the window mean is biased by
the transient by about N_f,min - N_f,asymptote; that bias does not matter
once it is below the run's statistical error (the half-window difference of
a stationary series has a standard error of about 2 se: SETTLE_Z = 2), or
below 5 % of N_f,min (SETTLE_REL), a quarter of the seed-to-seed spread of
N_max over the campaign (about 20 %), so that it cannot move a fitted
exponent beyond its noise. The half-window drift is there for the decays an
exponential does not follow (the fit's asymptote can sit on a slow tail).
Both terms are relative: no absolute number of flocs. A fit says
``settled``, and ``precise`` (se <= precision * N_f,min) when asked.

The equilibrium estimate (``n_f_eq``, :func:`equilibrium_estimate`). A
settled run's estimate is its window mean. A run that did not settle (one
that reached its continuation cap, ``capped``) is estimated by the mean of
N_f over its last quarter, 3 t_run/4 <= t <= t_run (``n_f_tail``), the rule
``"tail"``. Why, measured (docs/analysis.md "The equilibrium of a capped
run"): 29 capped campaign runs re-run with the same scene and seed to
t = 2400 (the first 600 bitwise the shipped runs) show that most capped
runs are not still decaying smoothly but sit on a plateau — N_f constant,
often for thousands of time units, with a rare coalescence now and then;
the exponential through the whole run misses such a staircase (its
asymptote falls between two steps and scatters from seed to seed), and
the window mean still holds the early decay. Against the long runs (their
mean over 1200..2400) the last-quarter mean at t = 600 is within 5 % on 17
of the 29 and biased by -0.16 in ln N_max on average (median 0; sd 0.33), the free
fit's asymptote -0.10 (sd 0.51), the window mean -0.31 (sd 0.34). The bias
is stated, not corrected: it comes from the late coalescences the run had
not yet made, which nothing in the run predicts.

Degenerate decays. When the fitted e-folding time 1/|b| is shorter than the
first output interval (|b| * dt_out > 1: nearly all of the decay happened
before the first sample, e.g. a single bond in the first interval), b is not
resolved by the samples: the data only say |b| > 1/dt_out. Such a fit keeps
its b but says ``b_censored = True`` with the reason in ``b_note``; law fits
leave it out of the b fit (docs/analysis.md) instead of letting an arbitrary
value (b = -17.9 on three shipped runs) weigh on it.

Long module: the estimator of a run's equilibrium (window, fits, settling
test, degenerate decays) is documented once, here, with its reasons; the
size distribution and the seed ensembles read the same window and fit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np
from floclab.engine.analysis.version import ANALYSIS_VERSION as ANALYSIS_VERSION
from scipy import optimize, stats

#: the window of docs/model.md §8 at the campaign's t_end = 200 (for reference;
#: the window is always the last three quarters of the run)
EQ_WINDOW = (50.0, 200.0)
#: share of the run at whose start the window begins
WINDOW_START = 0.25
#: a trend below this share of N_f,min is settled (module docstring)
SETTLE_REL = 0.05
#: ... or below this many standard errors of the window mean
SETTLE_Z = 2.0
#: share of the run at whose start the tail of an unsettled run's estimate begins
TAIL_START = 0.75
#: the rules of the equilibrium estimate n_f_eq (module docstring)
EQ_RULES = ("window", "tail")
#: window constant of the integrated autocorrelation time (Sokal 1997)
SOKAL_C = 5.0
#: legacy: the absolute excess [flocs] of estimator 1, read only from summaries
#: stored before ``settled`` was recorded
UNSETTLED_THRESHOLD = 0.5


def equilibrium_window(t_end: float) -> tuple[float, float]:
    """The window (t0, t1) = (t_end/4, t_end) of N_f,min and the size distribution."""
    if not t_end > 0:
        raise ValueError(f"t_end must be positive, got {t_end}")
    return (WINDOW_START * float(t_end), float(t_end))


def _window_mask(t: np.ndarray, window: tuple[float, float]) -> np.ndarray:
    eps = 1e-9 * max(1.0, abs(window[1]))
    mask = (t >= window[0] - eps) & (t <= window[1] + eps)
    if not mask.any():
        raise ValueError(f"window {window} holds no sample of t in [{t[0]}, {t[-1]}]")
    return mask


def nf_model(t, n_f_int, n_f_min, b):
    """N_f(t) = (N_f,int - N_f,min) e^(b t) + N_f,min."""
    return (n_f_int - n_f_min) * np.exp(b * np.asarray(t, dtype=float)) + n_f_min


def t_char_closed_form(n_particles: float, n_f_int: float, n_f_min: float, b: float):
    """t_char = ln[(N/2 - N_f,min) / (N_f,int - N_f,min)] / b, None when undefined.

    Undefined when N_f,min >= N/2 (N/2 flocs are never reached), when
    N_f,int <= N/2 already at t = 0 (then t_char = 0 is returned), or b == 0.
    """
    half = n_particles / 2.0
    if n_f_min >= half or b == 0.0:
        return None
    if n_f_int <= half:
        return 0.0
    return math.log((half - n_f_min) / (n_f_int - n_f_min)) / b


@dataclass
class NfFit:
    """Result of :func:`fit_nf` (counts dimensionless, times and 1/b in L/U0).

    n_f_int: initial flock count; n_f_min: equilibrium count (the window
    mean, or the free fit's asymptote in mode 'free'); b <= 0: the exponent;
    b_se: its standard error from the Jacobian (None if not estimable);
    t_char: time to N/2 flocs, None when undefined (N_f,min >= N/2); window:
    (t0, t1) of N_f,min; rms: rms residual of the fit [flocs]; mode: 'spec'
    or 'free'; unsettled: the fitted excess N_f - N_f,min at the start of the
    window [flocs] (a diagnostic; the test is ``settled``).
    n_f_min_se: standard error of the window mean (correlated_se);
    n_f_asymptote, n_f_asymptote_se: the free fit's asymptote and its error;
    trend, tolerance, settled: the settling test of the module docstring
    [flocs]; drift: the half-window difference (part of trend);
    precise: n_f_min_se <= precision * n_f_min (None when not asked);
    b_censored, b_note: the degenerate-decay rule; dt_out: the first output
    interval. n_f_tail: the mean over the run's last quarter; n_f_eq, eq_rule:
    the equilibrium estimate and its rule (:func:`equilibrium_estimate`).
    """

    n_particles: int
    n_f_int: float
    n_f_min: float
    b: float
    t_char: float | None
    window: tuple[float, float]
    b_se: float | None = None
    rms: float = 0.0
    mode: str = "spec"
    unsettled: float = 0.0
    n_f_min_se: float | None = None
    n_f_asymptote: float | None = None
    n_f_asymptote_se: float | None = None
    trend: float = 0.0
    drift: float = 0.0
    tolerance: float = 0.0
    settled: bool = True
    precise: bool | None = None
    b_censored: bool = False
    b_note: str | None = None
    dt_out: float | None = None
    n_f_tail: float | None = None
    n_f_eq: float | None = None
    eq_rule: str | None = None

    def as_dict(self) -> dict:
        d = asdict(self)
        d["window"] = [float(self.window[0]), float(self.window[1])]
        for k in ("n_f_int", "n_f_min", "b", "rms", "unsettled", "trend", "drift", "tolerance"):
            d[k] = float(d[k])
        for k in (
            "b_se",
            "n_f_min_se",
            "n_f_asymptote",
            "n_f_asymptote_se",
            "dt_out",
            "n_f_tail",
            "n_f_eq",
        ):
            if d[k] is not None:
                d[k] = float(d[k]) if math.isfinite(d[k]) else None  # strict JSON has no NaN
        d["settled"] = bool(self.settled)
        d["b_censored"] = bool(self.b_censored)
        return d

    def curve(self, t) -> np.ndarray:
        return nf_model(t, self.n_f_int, self.n_f_min, self.b)


def _initial_b(t, y, n_int, n_min):
    """A starting b from the first crossing of the half-way level (always < 0)."""
    half = n_min + 0.5 * (n_int - n_min)
    below = np.flatnonzero(y <= half)
    t_half = t[below[0]] if below.size and t[below[0]] > 0 else max(t[-1] / 4.0, 1e-6)
    return -math.log(2.0) / t_half


def correlated_se(values: np.ndarray) -> float | None:
    """Standard error of the mean of a correlated series, sqrt(var * tau_int / n).

    tau_int = 1 + 2 sum_k rho_k is the integrated autocorrelation time in
    samples, summed up to Sokal's self-consistent window (the first lag M
    with M >= SOKAL_C * tau_int(M)), the standard estimator of Markov-chain
    and molecular-dynamics analysis; it needs a series several times longer
    than its correlation time. None for fewer than 4 values; 0 for a
    constant series.
    """
    v = np.asarray(values, dtype=float)
    n = v.size
    if n < 4:
        return None
    d = v - v.mean()
    var = float(np.mean(d * d))
    if var == 0.0:
        return 0.0
    f = np.fft.rfft(d, 2 * n)
    acf = np.fft.irfft(f * np.conj(f))[:n] / (var * n)
    tau = 1.0
    for m in range(1, n):
        tau += 2.0 * acf[m]
        if m >= SOKAL_C * tau:
            break
    tau = max(tau, 1.0)
    return float(math.sqrt(var * tau / n))


def tail_mean(t: np.ndarray, y: np.ndarray) -> float:
    """Mean of N_f over the run's last quarter, t0 + TAIL_START (t_end - t0) <= t <= t_end."""
    t = np.asarray(t, dtype=float)
    start = t[0] + TAIL_START * (t[-1] - t[0])
    return float(np.asarray(y, dtype=float)[t >= start - 1e-9 * max(1.0, abs(t[-1]))].mean())


def equilibrium_estimate(settled: bool, window_mean: float, tail: float) -> tuple[float, str]:
    """The run's equilibrium N_f and its rule: the window mean when settled, else the
    last quarter's mean (module docstring: why, and its bias on capped runs)."""
    return (float(window_mean), "window") if settled else (float(tail), "tail")


def settling(
    t: np.ndarray,
    y: np.ndarray,
    window: tuple[float, float],
    n_f_min: float,
    asymptote: float | None,
    curve: np.ndarray | None,
) -> dict[str, Any]:
    """The settling test of the module docstring on a window of N_f(t).

    t, y: the run's frames; n_f_min: the window mean; asymptote: the free
    fit's N_f,min (None: not available, the drift alone decides); curve: the
    free fit at t (the fluctuation is taken about it; None: about the window
    mean). Returns se, drift, trend, tolerance and settled (flocs).
    """
    mask = _window_mask(t, window)
    yw = y[mask]
    resid = yw - (curve[mask] if curve is not None else yw.mean())
    se = correlated_se(resid)
    half = yw.size // 2
    drift = float(yw[:half].mean() - yw[half:].mean()) if half >= 1 else 0.0
    bias = float(n_f_min - asymptote) if asymptote is not None else 0.0
    trend = max(bias, drift)
    tolerance = max(SETTLE_REL * n_f_min, SETTLE_Z * (se or 0.0))
    return {
        "se": se,
        "drift": drift,
        "trend": trend,
        "tolerance": tolerance,
        "settled": bool(trend <= tolerance),
    }


def fit_nf(
    t,
    n_f,
    n_particles: int,
    window: tuple[float, float] | None = None,
    *,
    mode: Literal["spec", "free"] = "spec",
    precision: float | None = None,
) -> NfFit:
    """Fit N_f(t) = (N_f,int - N_f,min) e^(b t) + N_f,min with b <= 0.

    t: (F,) model times, increasing, t[0] the start; n_f: (F,) floc counts;
    n_particles: N. window: the N_f,min window (default
    :func:`equilibrium_window` of the run's length: its last three quarters).
    precision: when given, the fit says whether the window mean's standard
    error is at most this share of N_f,min (``precise``). See the module
    docstring for the two modes, the settling test and censored b. Raises
    ValueError naming the argument for inconsistent input.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(n_f, dtype=float)
    if t.ndim != 1 or t.shape != y.shape or t.size < 3:
        raise ValueError(f"t and n_f must be 1-D of the same length >= 3, got {t.shape}, {y.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(y))):
        raise ValueError("t and n_f must be finite")
    if np.any(np.diff(t) <= 0):
        raise ValueError("t must be strictly increasing")
    if n_particles < 1:
        raise ValueError(f"n_particles must be >= 1, got {n_particles}")
    if np.any(y < 1) or np.any(y > n_particles):
        raise ValueError(f"n_f must lie within 1..n_particles={n_particles}")
    if precision is not None and not precision > 0:
        raise ValueError(f"precision must be positive, got {precision}")
    if window is None:
        window = equilibrium_window(t[-1] - t[0])
        window = (window[0] + t[0], window[1] + t[0])
    window = (float(window[0]), float(window[1]))
    if not window[0] < window[1]:
        raise ValueError(f"window must be (t0, t1) with t0 < t1, got {window}")
    if mode not in ("spec", "free"):
        raise ValueError(f"mode must be 'spec' or 'free', got {mode!r}")
    n_int = float(y[0])
    window_mean = float(y[_window_mask(t, window)].mean())
    tt = t - t[0]
    free = _fit_free(tt, y, n_int, window_mean, n_particles)
    if mode == "free":
        n_int, n_min, b, b_se, rms = free[0], free[1], free[2], free[3], free[4]
    elif n_int - window_mean <= 0:
        n_min = window_mean
        b, b_se, rms = 0.0, None, float(np.sqrt(np.mean((y - n_min) ** 2)))
    else:
        n_min = window_mean
        b, b_se, rms = _fit_b(tt, y, n_int, n_min)
    asymptote, asymptote_se = free[1], free[5]
    test = settling(t, y, window, window_mean, asymptote, nf_model(tt, free[0], free[1], free[2]))
    unsettled = float((n_int - n_min) * math.exp(b * (window[0] - t[0]))) if b < 0 else 0.0
    tail = tail_mean(t, y)
    n_eq, rule = equilibrium_estimate(test["settled"], window_mean, tail)
    dt_out = float(t[1] - t[0])
    censored = b < 0 and -b * dt_out > 1.0
    note = (
        f"b unresolved: its e-folding time 1/|b| = {-1.0 / b:.3g} is shorter than the first "
        f"output interval {dt_out:g} (the decay happened before the first sample; only "
        f"|b| > {1.0 / dt_out:.3g} is known), so b is censored and left out of b fits"
        if censored
        else None
    )
    return NfFit(
        unsettled=max(unsettled, 0.0),
        n_particles=int(n_particles),
        n_f_int=n_int,
        n_f_min=n_min,
        b=b,
        t_char=t_char_closed_form(n_particles, n_int, n_min, b),
        window=window,
        b_se=b_se,
        rms=rms,
        mode=mode,
        n_f_min_se=test["se"],
        n_f_asymptote=asymptote,
        n_f_asymptote_se=asymptote_se,
        trend=test["trend"],
        drift=test["drift"],
        tolerance=test["tolerance"],
        settled=test["settled"],
        precise=None
        if precision is None
        else bool(test["se"] is not None and test["se"] <= precision * window_mean),
        b_censored=bool(censored),
        b_note=note,
        dt_out=dt_out,
        n_f_tail=tail,
        n_f_eq=n_eq,
        eq_rule=rule,
    )


def _se_from_jac(res, dof_extra: int = 0) -> np.ndarray | None:
    J = res.jac
    dof = res.fun.size - J.shape[1] - dof_extra
    if dof <= 0:
        return None
    s2 = 2.0 * res.cost / dof
    try:
        cov = s2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        return None
    return np.sqrt(np.clip(np.diag(cov), 0, None))


def _fit_b(t, y, n_int, n_min):
    amp = n_int - n_min

    def resid(p):
        return amp * np.exp(p[0] * t) + n_min - y

    b0 = _initial_b(t, y, n_int, n_min)
    res = optimize.least_squares(
        resid,
        [b0],
        bounds=([-np.inf], [0.0]),
        method="trf",
        x_scale=[abs(b0)],
        xtol=1e-12,
        ftol=1e-12,
    )
    b = min(float(res.x[0]), 0.0)
    se = _se_from_jac(res)
    rms = float(np.sqrt(np.mean(res.fun**2)))
    return b, (None if se is None else float(se[0])), rms


def _fit_free(t, y, n_int, n_min, n_particles):
    def resid(p):
        return nf_model(t, p[0], p[1], p[2]) - y

    b0 = _initial_b(t, y, n_int, n_min)
    x0 = [min(max(n_int, n_min + 1e-6), n_particles), max(n_min, 1.0), b0]
    lo = [1.0, 1.0, -np.inf]
    hi = [float(n_particles), float(n_particles), 0.0]
    x0 = [min(max(v, lo_i + 1e-9), hi_i - 1e-9) for v, lo_i, hi_i in zip(x0, lo, hi)]
    res = optimize.least_squares(
        resid, x0, bounds=(lo, hi), method="trf", x_scale=[n_particles, n_particles, abs(b0)]
    )
    se = _se_from_jac(res)
    rms = float(np.sqrt(np.mean(res.fun**2)))
    return (
        float(res.x[0]),
        float(res.x[1]),
        min(float(res.x[2]), 0.0),
        None if se is None else float(se[2]),
        rms,
        None if se is None else float(se[1]),
    )


# ------------------------------------------------------------------ log-normal
def fit_lognormal(samples, *, discrete: bool = False) -> dict:
    """Fit a log-normal to positive samples; return mu, sigma and goodness of fit.

    Continuous (default): maximum likelihood, mu = mean(ln x), sigma =
    std(ln x) (ddof 0). ``discrete=True`` treats the samples as integers >= 1
    (floc sizes N_p,local) drawn from a log-normal rounded to the nearest
    integer, P(k) = F(k + 1/2) - F(k - 1/2) for k >= 2 and P(1) = F(3/2), and
    maximises that likelihood. Goodness of fit: ``ks`` the Kolmogorov-Smirnov
    distance between the empirical and fitted CDFs (at the integers when
    discrete), and for discrete data ``r2``, the coefficient of determination
    of the histogram of probabilities. Pooled frames are correlated, so no
    p-value is reported.
    """
    x = np.asarray(samples, dtype=float).ravel()
    if x.size < 2:
        raise ValueError(f"samples: need at least 2 values, got {x.size}")
    if not (np.all(np.isfinite(x)) and np.all(x > 0)):
        raise ValueError("samples must be finite and positive")
    lx = np.log(x)
    mu, sigma = float(lx.mean()), float(lx.std())
    if not discrete:
        if sigma == 0.0:
            return {"mu": mu, "sigma": 0.0, "ks": 0.0, "n_samples": int(x.size), "discrete": False}
        ks = float(stats.kstest(x, stats.lognorm(s=sigma, scale=math.exp(mu)).cdf).statistic)
        return {"mu": mu, "sigma": sigma, "ks": ks, "n_samples": int(x.size), "discrete": False}
    k = np.rint(x).astype(np.int64)
    if np.any(np.abs(x - k) > 1e-9):
        raise ValueError("samples must be integers when discrete=True")
    values, counts = np.unique(k, return_counts=True)
    if values.size == 1:
        return {
            "mu": math.log(values[0]),
            "sigma": 0.0,
            "ks": 0.0,
            "r2": 1.0,
            "n_samples": int(x.size),
            "discrete": True,
        }

    def probs(m, s, vals):
        upper = stats.norm.cdf((np.log(vals + 0.5) - m) / s)
        lower = np.where(
            vals <= 1, 0.0, stats.norm.cdf((np.log(np.maximum(vals - 0.5, 1e-300)) - m) / s)
        )
        return np.clip(upper - lower, 1e-300, None)

    def nll(p):
        return -float(np.sum(counts * np.log(probs(p[0], math.exp(p[1]), values))))

    res = optimize.minimize(
        nll,
        [mu, math.log(max(sigma, 0.05))],
        method="Nelder-Mead",
        options={"xatol": 1e-7, "fatol": 1e-9, "maxiter": 4000},
    )
    mu, sigma = float(res.x[0]), float(math.exp(res.x[1]))
    grid = np.arange(1, values.max() + 1)
    p_grid = probs(mu, sigma, grid)
    emp = np.zeros(grid.size)
    emp[values - 1] = counts / counts.sum()
    ks = float(np.max(np.abs(np.cumsum(emp) - np.cumsum(p_grid))))
    ss_res = float(np.sum((emp - p_grid) ** 2))
    ss_tot = float(np.sum((emp - emp.mean()) ** 2))
    r2 = 1.0 - ss_res / ss_tot if ss_tot > 0 else 1.0
    return {
        "mu": mu,
        "sigma": sigma,
        "ks": ks,
        "r2": float(r2),
        "n_samples": int(x.size),
        "discrete": True,
    }


def size_distribution(labels, t, window: tuple[float, float]) -> dict:
    """Floc size distribution pooled over the frames of ``window``.

    labels: (F, N) floc label per particle; t: (F,). Every floc of every
    frame in the window counts once (a number distribution of N_p,local).
    Returns sizes (1..max), counts, pdf (share of flocs of each size), the
    mean floc size, the frame count and the discrete log-normal fit.
    """
    labels = np.asarray(labels)
    mask = _window_mask(np.asarray(t, dtype=float), window)
    pooled = [np.bincount(frame)[np.bincount(frame) > 0] for frame in labels[mask]]
    sizes = np.concatenate(pooled)
    top = int(sizes.max())
    counts = np.bincount(sizes, minlength=top + 1)[1:]
    return {
        "sizes": list(range(1, top + 1)),
        "counts": counts.astype(int).tolist(),
        "pdf": (counts / counts.sum()).tolist(),
        "mean_size": float(sizes.mean()),
        "n_frames": int(mask.sum()),
        "lognormal": fit_lognormal(sizes, discrete=True),
    }


# ------------------------------------------------------------------ summaries
def summarize(result) -> dict:
    """JSON-safe summary of one run (a floclab.engine.dem.result.Result).

    Keys: t, n_f (lists), n_particles, completed, window, n_f_int, n_f_min
    (the window mean), n_f_asymptote (the free fit's), n_f_eq and eq_rule
    (the equilibrium estimate: the window mean of a settled run, the last
    quarter's mean of an unsettled one), b, b_se, t_char
    (None = undefined), fit (NfFit.as_dict()), size_distribution (with its
    log-normal mu, sigma, ks, r2), n_max (= N / n_f_min), record (the run's
    St, Co, D, phi, rho_s, W, N, n_f_min, b, seed and the estimate's
    diagnostics: one input of the law fits), settled (the settling test of
    the module docstring), continuation (the runner's record of a run
    continued until settled: None for a run of fixed length), capped (the
    run reached its cap unsettled), warnings (a sentence per problem, empty
    when none) and, for two-particle runs, gap. The window is the last three
    quarters of what the run actually covered (a continued run: up to where
    it stopped).
    """
    t = np.asarray(result.t, dtype=float)
    n_f = np.asarray(result.n_f)
    n = int(result.n_particles)
    scene = result.scene
    if t.size < 3:
        raise ValueError(f"result: {t.size} frames are too few to analyse")
    window = equilibrium_window(t[-1])
    continuation = getattr(result, "continuation", None)
    precision = (continuation or {}).get("precision")
    fit = fit_nf(t, n_f, n, window, precision=precision)
    capped = bool((continuation or {}).get("capped", False))
    fd = fit.as_dict()
    out = {
        "t": t.tolist(),
        "n_f": n_f.astype(int).tolist(),
        "n_particles": n,
        "completed": bool(result.completed),
        "window": list(fit.window),
        "n_f_int": fit.n_f_int,
        "n_f_min": fit.n_f_min,
        "n_f_asymptote": fd["n_f_asymptote"],
        "n_f_eq": fd["n_f_eq"],
        "eq_rule": fit.eq_rule,
        "b": fit.b,
        "b_se": fd["b_se"],
        "t_char": fit.t_char,
        "n_max": n / fit.n_f_min,
        "fit": fd,
        "size_distribution": size_distribution(result.labels, t, fit.window),
        "record": {
            "St": float(scene.St),
            "Co": float(scene.Co),
            "D": float(scene.D),
            "phi": float(scene.volume_fraction),
            "rho_s": float(scene.rho_s),
            "W": float(scene.W),
            "N": n,
            "n_f_min": fit.n_f_min,
            "b": fit.b,
            "seed": int(scene.seed),
            "n_f_min_se": fd["n_f_min_se"],
            "n_f_asymptote": fd["n_f_asymptote"],
            "n_f_asymptote_se": fd["n_f_asymptote_se"],
            "n_f_eq": fd["n_f_eq"],
            "eq_rule": fit.eq_rule,
            "trend": fd["trend"],
            "tolerance": fd["tolerance"],
            "b_censored": fd["b_censored"],
            "t_run": float(t[-1]),
            "capped": capped,
        },
        "continuation": continuation,
        "capped": capped,
    }
    out["settled"] = fit.settled
    warnings = [] if fit.settled else [unsettled_warning(fit, capped=capped)]
    if fit.b_censored and fit.b_note:
        warnings.append(fit.b_note)
    out["warnings"] = warnings
    if result.gap is not None:
        out["gap"] = np.asarray(result.gap, dtype=float).tolist()
    return out


def unsettled_warning(fit: NfFit, t_end: float | None = None, *, capped: bool = False) -> str:
    """The sentence that flags an unsettled fit (results, analyze, plots, reports)."""
    text = (
        f"not settled: N_f still drifts in the equilibrium window "
        f"{fit.window[0]:g}..{fit.window[1]:g} (trend {fit.trend:.3g} flocs: window mean "
        f"{fit.n_f_min:.3g}, the fit's asymptote "
        + ("n/a" if fit.n_f_asymptote is None else f"{fit.n_f_asymptote:.3g}")
        + f"; tolerance {fit.tolerance:.3g} = max({SETTLE_REL:g} N_f,min, "
        f"{SETTLE_Z:g} se)), so N_f,min is biased high; the equilibrium estimate n_f_eq is "
        + ("n/a" if fit.n_f_eq is None else f"{fit.n_f_eq:.3g}")
        + " (the last quarter's mean)"
    )
    if capped:
        text += "; the run reached its continuation cap (t_max) before it settled"
    else:
        text += (
            "; continue it (scene 'settle': {'t_max': ...} runs on until settled) "
            "or see n_f_asymptote"
        )
    return text


def spread(values: Sequence[float | None]) -> dict:
    v = np.asarray([x for x in values if x is not None], dtype=float)
    if v.size == 0:
        return {"mean": None, "std": None, "sem": None, "min": None, "max": None, "n": 0}
    std = float(v.std(ddof=1)) if v.size > 1 else 0.0
    return {
        "mean": float(v.mean()),
        "std": std,
        "sem": std / math.sqrt(v.size),
        "min": float(v.min()),
        "max": float(v.max()),
        "n": int(v.size),
    }


PARAMETER_KEYS = ("St", "Co", "D", "phi", "rho_s", "W", "N")


def ensemble(summaries: Sequence[dict]) -> dict:
    """Means and spreads over seeds of one parameter set.

    summaries: outputs of :func:`summarize` (runs differing only in seed;
    ValueError otherwise). For n_f_min, b, t_char, n_max and the log-normal
    mu, sigma: mean, std (ddof 1), standard error, min, max and n. t_char
    statistics use the runs where it is defined; ``t_char_undefined`` counts
    the others. When all runs share a time grid, the mean and std of N_f(t)
    and ``fit_of_mean``, the exponential fit of the mean curve. ``record``:
    the parameters with the mean n_f_min and b.
    """
    if len(summaries) == 0:
        raise ValueError("summaries: empty")
    first = summaries[0].get("record", {})
    for i, s in enumerate(summaries[1:], start=1):
        rec = s.get("record", {})
        for key in PARAMETER_KEYS:
            if key in first and key in rec and not math.isclose(first[key], rec[key], rel_tol=1e-9):
                raise ValueError(
                    f"summaries[{i}].record.{key}={rec[key]} differs from summaries[0] "
                    f"({first[key]}): an ensemble is over seeds of one parameter set"
                )
    out: dict[str, Any] = {
        "n_runs": len(summaries),
        "seeds": [s.get("record", {}).get("seed") for s in summaries],
        "n_f_min": spread([s["n_f_min"] for s in summaries]),
        "b": spread([s["b"] for s in summaries]),
        "t_char": spread([s["t_char"] for s in summaries]),
        "t_char_undefined": sum(1 for s in summaries if s["t_char"] is None),
        "unsettled_runs": sum(1 for s in summaries if s.get("settled") is False),
        "n_max": spread([s.get("n_max") for s in summaries]),
    }
    lognormals = [s.get("size_distribution", {}).get("lognormal") for s in summaries]
    if all(ln is not None for ln in lognormals):
        out["lognormal_mu"] = spread([ln["mu"] for ln in lognormals])
        out["lognormal_sigma"] = spread([ln["sigma"] for ln in lognormals])
    grids: list[Any] = [s.get("t") for s in summaries]
    if all(g is not None for g in grids) and all(len(g) == len(grids[0]) for g in grids):
        if all(np.allclose(g, grids[0]) for g in grids):
            curves = np.asarray([s["n_f"] for s in summaries], dtype=float)
            out["t"] = list(grids[0])
            out["n_f_mean"] = curves.mean(axis=0).tolist()
            out["n_f_std"] = (
                curves.std(axis=0, ddof=1) if len(summaries) > 1 else np.zeros(curves.shape[1])
            ).tolist()
            n = summaries[0].get("n_particles")
            window = summaries[0].get("window")
            if n is not None and len(grids[0]) >= 3:
                out["fit_of_mean"] = fit_nf(
                    grids[0], curves.mean(axis=0), n, None if window is None else tuple(window)
                ).as_dict()
    if first:
        rec = {k: first[k] for k in PARAMETER_KEYS if k in first}
        rec.update({"n_f_min": out["n_f_min"]["mean"], "b": out["b"]["mean"]})
        out["record"] = rec
    return out
