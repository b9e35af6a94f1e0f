"""Per-run equilibrium estimates and the design points they belong to.

docs/analysis.md "floclab's law". A campaign record carries the window mean
N_f,min of its run (engine.analysis.observables) and the fit of
N_f(t) = (N_f,int - N_f,min) e^(b t) + N_f,min behind it. For a run that had
not settled the window mean is biased high, because the fitted curve is
still falling in the window. What a record allows, in order:

* a record that carries ``n_f_eq`` (the run estimator's equilibrium
  estimate, engine.analysis.observables: the window mean of a settled run,
  the last quarter's mean of an unsettled one, ``eq_rule``): that;
* a settled run: its window mean (the settled records' window follows the
  run's length: issue 22 part 1);
* a run flagged ``unsettled`` whose record carries ``n_f_asymptote`` (the
  free fit's asymptote, reported by the settling estimator beside the
  window mean; a run continued to its cap and still unsettled, ``capped``,
  is one of them): that asymptote;
* else, for a run flagged ``unsettled`` with b < 0 (the records of engine
  0.2.0): the asymptote of the run's own fit at its b. With the curve A e^(b t) + N_inf and
  A = N_f,int - N_inf, the window mean over (t0, t1) is
  m = N_inf + A k, k = (e^(b t0) - e^(b t1)) / (|b| (t1 - t0)), hence
  N_inf = (m - N_f,int k) / (1 - k), clipped to [1, N]
  (window (50, 200) and N_f,int = N for the campaign's records);
* else the window mean.

Censored runs. A box of N particles shows N_max = N / N_f,min only within
[1, N]: a run that ends in one floc (N_f,min <= 1) says N_max >= N, one
without aggregation (N_f,min >= N) says N_max <= 1. They are kept as
censored observations (``censor`` +1 / -1), never as values.

Degenerate b. A record may say ``b_censored`` (the settling estimator:
1/|b| shorter than the first output interval) or ``b_degenerate``; without
either field, a run whose fitted decay time 1/|b| is shorter than
:data:`B_DEGENERATE_TIME` (a fraction of the first output interval: a
single bond in the first interval) is excluded from the b fits, with the
reason.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

#: equilibrium window of the shipped records (engine.analysis.observables.EQ_WINDOW)
WINDOW = (50.0, 200.0)
#: a fitted decay time 1/|b| below this (model time) is a single bond in the first
#: output interval (the campaign's frames are 0.5 apart), not a rate
B_DEGENERATE_TIME = 0.2
#: inputs of a design point, in order
POINT_KEYS = ("St", "Co", "D", "phi", "rho_s", "W")


def _get(rec: dict, key: str, default=None):
    v = rec.get(key, default)
    return default if v is None or v == "" else v


@dataclass
class RunEstimates:
    """Per-run columns (all arrays of the same length)."""

    inputs: dict[str, np.ndarray]  # St, Co, D, phi, rho_s, W
    N: np.ndarray
    n_f_window: np.ndarray  # the window mean as recorded
    n_f_eq: np.ndarray  # the equilibrium estimate used (module doc)
    source: np.ndarray  # 'record', 'asymptote-field', 'fit-asymptote' or 'window'
    censor: np.ndarray  # +1: N_max >= N; -1: N_max <= 1; 0: a value
    b: np.ndarray
    b_ok: np.ndarray  # usable for the b fits
    b_reason: list[str | None]
    point: np.ndarray  # design-point index of each run
    settled: np.ndarray
    capped: np.ndarray  # continued to the cap and still unsettled (settling estimator)

    @property
    def log_n_max(self) -> np.ndarray:
        return np.log(self.N / self.n_f_eq)

    @property
    def n_points(self) -> int:
        return int(self.point.max()) + 1 if self.point.size else 0


def fit_asymptote(n_window, N, b, window=WINDOW) -> np.ndarray:
    """Asymptote of each run's own fit at its b (module doc); b >= 0 leaves the mean."""
    n_window, N, b = (np.asarray(v, dtype=float) for v in (n_window, N, b))
    t0, t1 = window
    decaying = b < 0
    rate = np.where(decaying, -b, 1.0)
    k = np.where(decaying, (np.exp(-rate * t0) - np.exp(-rate * t1)) / (rate * (t1 - t0)), 0.0)
    est = (n_window - N * k) / (1.0 - k)
    return np.clip(np.where(decaying, est, n_window), 1.0, N)


def point_index(rows: Sequence[dict]) -> np.ndarray:
    """One index per design point (the same inputs: its seeds together)."""
    ids: dict[tuple, int] = {}
    return np.array(
        [ids.setdefault(tuple(round(float(r[k]), 12) for k in POINT_KEYS), len(ids)) for r in rows],
        dtype=int,
    )


def run_estimates(records: Sequence[dict], *, correct: bool = True) -> RunEstimates:
    """The equilibrium estimate, censoring and b usability of every run (module doc).

    ``correct=False`` keeps the window means (for the comparison in the docs).
    Runs without an N_f,min (failed runs) must be dropped by the caller.
    """
    if len(records) == 0:
        raise ValueError("records: no runs given")
    for i, r in enumerate(records):
        for k in (*POINT_KEYS, "N", "n_f_min", "b"):
            v = _get(r, k)
            if v is None or not math.isfinite(float(v)):
                raise ValueError(f"records[{i}].{k} is missing or not finite")
    cols = {k: np.array([float(r[k]) for r in records]) for k in POINT_KEYS}
    N = np.array([float(r["N"]) for r in records])
    n_win = np.array([float(r["n_f_min"]) for r in records])
    b = np.array([float(r["b"]) for r in records])
    if np.any(b > 0):
        raise ValueError("records: b must be <= 0 (a decay rate)")
    unsettled = np.array([bool(_get(r, "unsettled", False)) for r in records])
    asym = np.array([float(_get(r, "n_f_asymptote", math.nan)) for r in records])
    capped = np.array([str(_get(r, "capped", "")).lower() in ("1", "true") for r in records])
    eq = np.array([float(_get(r, "n_f_eq", math.nan)) for r in records])
    source = np.full(len(records), "window", dtype=object)
    n_eq = n_win.copy()
    if correct:
        own = np.isfinite(eq)
        n_eq[own] = np.clip(eq[own], 1.0, N[own])
        source[own] = "record"
        has = ~own & np.isfinite(asym) & unsettled
        n_eq[has] = np.clip(asym[has], 1.0, N[has])
        source[has] = "asymptote-field"
        fix = ~own & ~has & unsettled & (b < 0)
        n_eq[fix] = fit_asymptote(n_win[fix], N[fix], b[fix])
        source[fix] = "fit-asymptote"
    # the box's bounds: on the run's own estimate when it gives one (a capped run whose
    # last quarter is one floc ended in one floc), else on the window mean as recorded
    basis = np.where(source == "record", n_eq, n_win)
    censor = np.where(basis <= 1.0, 1, np.where(basis >= N, -1, 0))
    # a run that ended in one floc is censored whatever its correction says
    n_eq = np.where(censor == 1, 1.0, np.where(censor == -1, N, n_eq))
    b_ok = np.ones(len(records), dtype=bool)
    reasons: list[str | None] = [None] * len(records)
    for i, r in enumerate(records):
        flag = _get(r, "b_censored", _get(r, "b_degenerate"))
        if censor[i] == -1:
            b_ok[i], reasons[i] = False, "no aggregation: b is meaningless"
        elif b[i] == 0.0:
            b_ok[i], reasons[i] = False, "b == 0: no measurable decay"
        elif flag is not None and str(flag).lower() in ("1", "true", "yes"):
            b_ok[i], reasons[i] = False, "degenerate fit (flagged by the run's estimator)"
        elif flag is None and -1.0 / b[i] < B_DEGENERATE_TIME:
            b_ok[i], reasons[i] = (
                False,
                f"1/|b| = {-1.0 / b[i]:.3g} < {B_DEGENERATE_TIME}: a single bond in the first "
                "output interval",
            )
    return RunEstimates(
        inputs=cols,
        N=N,
        n_f_window=n_win,
        n_f_eq=n_eq,
        source=source,
        censor=censor,
        b=b,
        b_ok=b_ok,
        b_reason=reasons,
        point=point_index(records),
        settled=~unsettled,
        capped=capped,
    )


@dataclass
class DesignPoints:
    """One row per design point: inputs, N, and its seeds' ensemble estimates."""

    inputs: dict[str, np.ndarray]
    N: np.ndarray
    log_n_max: np.ndarray  # ln(N / mean of the seeds' N_f estimates)
    log_b: np.ndarray  # mean ln|b| of its usable seeds (nan: none)
    n_runs: np.ndarray
    censor: np.ndarray  # +1 / -1 when every seed is censored that way, else 0


def design_points(runs: RunEstimates, n_f_est: np.ndarray | None = None) -> DesignPoints:
    """Aggregate the runs by design point (``n_f_est``: per-run N_f to average, default
    the equilibrium estimates)."""
    n_f = runs.n_f_eq if n_f_est is None else n_f_est
    P = runs.n_points
    first = np.array([np.flatnonzero(runs.point == j)[0] for j in range(P)])
    log_n = np.empty(P)
    log_b = np.full(P, np.nan)
    n_runs = np.zeros(P, dtype=int)
    censor = np.zeros(P, dtype=int)
    for j in range(P):
        m = runs.point == j
        n_runs[j] = int(m.sum())
        log_n[j] = math.log(runs.N[first[j]] / float(n_f[m].mean()))
        if np.all(runs.censor[m] == 1):
            censor[j] = 1
        elif np.all(runs.censor[m] == -1):
            censor[j] = -1
        mb = m & runs.b_ok
        if mb.any():
            log_b[j] = float(np.mean(np.log(-runs.b[mb])))
    return DesignPoints(
        inputs={k: v[first] for k, v in runs.inputs.items()},
        N=runs.N[first],
        log_n_max=log_n,
        log_b=log_b,
        n_runs=n_runs,
        censor=censor,
    )
