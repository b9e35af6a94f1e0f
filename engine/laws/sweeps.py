"""floclab's law against the one-at-a-time sweeps around the paper case: its exponents there.

docs/analysis.md "floclab's law: how far to trust it" (the exponents table).
engine.laws.validation.oat_figures reports them. Three comparisons of the
law's slopes with the sweeps' (engine.campaign.design.oat_exponents):

* :func:`local_exponents`: the law's derivative at the paper case;
* :func:`sweep_exponents`: the law's secant along each sweep by the sweeps'
  own estimator (like for like with the one-at-a-time exponents, which are
  secants across Table 1's range);
* :func:`sweep_differences`: the sweeps' own slope between the values next
  to the paper case, with its bootstrap interval, beside the law's between
  the same inputs (like for like with a local derivative).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from floclab.engine.laws.equilibrium import run_estimates
from floclab.engine.laws.evaluation import INPUTS, FittedLaw
from floclab.engine.laws.floclab_form import logs_of

#: the paper case (Zhao et al. 2020 §3; phi of N = 50, D = 0.1 in a 2 x 2 box)
PAPER_CASE = {"St": 0.1, "Co": 5e-4, "D": 0.1, "phi": math.pi * 50 * 0.01 / 24, "rho_s": 1.0}


def local_exponents(law: FittedLaw, point: dict[str, float], h: float = 1e-3) -> dict[str, float]:
    """d ln N_max / d ln x_k of the law (unbounded) at a point; W as ln(1 + W), one-sided."""
    logs = {
        k: float(v[0]) for k, v in logs_of({k: np.array([v]) for k, v in point.items()}).items()
    }
    out = {}
    for k in INPUTS:
        up = {**logs, k: logs[k] + h}
        down = {**logs, k: logs[k] - h} if not (k == "W1" and logs[k] - h < 0) else logs
        step = h if down is logs else 2 * h
        vals = []
        for pt in (up, down):
            arr = {q: np.array([v]) for q, v in pt.items()}
            lv = (
                law.surrogate.log_n_max(arr)
                if law.surrogate is not None
                else law.n_max.log_value(arr)
            )
            vals.append(float(np.asarray(lv).ravel()[0]))
        out[k] = (vals[0] - vals[1]) / step
    return out


def sweep_exponents(law: FittedLaw, oat_records: Sequence[dict]) -> dict[str, float | None]:
    """The law's slope along each one-at-a-time sweep, by the sweeps' own estimator.

    For each input, the law's ln N_max (unbounded) at the sweep's values with
    the others at the paper case (phi and D each varied with the other held,
    as the sweeps' D exponent is corrected to fixed phi), regressed on ln x
    (ln(1 + W)) over the values whose runs the sweeps' estimator keeps
    (engine.campaign.design.oat_exponents: OAT_CAP_FLOCS < N_f,min < N).
    The like-for-like comparison: the sweeps' exponents are secants across
    the whole range (the W sweep has one value below 1/pi), not derivatives.
    """
    from floclab.engine.campaign.design import OAT_CAP_FLOCS

    runs = run_estimates(oat_records, correct=False)
    x = runs.inputs
    base = {**PAPER_CASE, "W": 0.0}
    held = {k: np.isclose(x[k], base[k], rtol=1e-6, atol=1e-12) for k in base}
    out: dict[str, float | None] = {}
    for name, col in (
        ("St", "St"),
        ("Co", "Co"),
        ("D", "D"),
        ("phi", "phi"),
        ("rho_s", "rho_s"),
        ("W1", "W"),
    ):
        others = np.ones(runs.N.shape, dtype=bool)
        for k in base:
            if k == col or (col == "D" and k == "phi") or (col == "phi" and k == "D"):
                continue
            others &= held[k]
        if col == "D":
            others &= runs.N == 50
        ok = others & (runs.n_f_window > OAT_CAP_FLOCS) & (runs.n_f_window < runs.N)
        values = np.unique(x[col][ok])
        if values.size < 2:
            out[name] = None
            continue
        pts = {k: np.full(values.size, v) for k, v in base.items()}
        pts[col] = values
        logs = logs_of(pts)
        lv = (
            law.surrogate.log_n_max(logs)
            if law.surrogate is not None
            else law.n_max.log_value(logs)
        )
        lx = np.log1p(values) if col == "W" else np.log(values)
        weights = np.array([int((ok & np.isclose(x[col], v)).sum()) for v in values], dtype=float)
        A = np.column_stack([np.ones(values.size), lx]) * np.sqrt(weights)[:, None]
        coef = np.linalg.lstsq(A, np.asarray(lv) * np.sqrt(weights), rcond=None)[0]
        out[name] = float(coef[1])
    return out


def sweep_differences(
    law: FittedLaw, oat_records: Sequence[dict], *, n_boot: int = 1000, seed: int = 0
) -> dict[str, dict[str, Any]]:
    """The sweeps' own local slope at the paper case beside the law's, like for like.

    The one-at-a-time exponents are secants over the whole Table-1 range; the
    response curves, so a derivative at the paper case need not lie in their
    intervals. Here each sweep's slope between the values next to the paper
    case (centred when the case lies inside the sweep, else one-sided from it)
    of the runs' mean ln N_max (the sweeps' estimator: window means, runs with
    OAT_CAP_FLOCS < N_f,min < N), with a 95 % bootstrap over runs, beside the
    law's slope (unbounded ln N_max) between the same two inputs. phi is the N
    sweep (phi ~ N at D = 0.1); D is at N = 50 and corrected to fixed phi as the
    sweeps' exponent is (e_D = e_D|N - 2 e_phi, the bootstraps paired).
    """
    from floclab.engine.campaign.design import OAT_CAP_FLOCS
    from floclab.engine.campaign.design import PAPER_CASE as SWEEP_CASE

    rng = np.random.default_rng(seed)
    cols = {
        k: np.array([float(r[k]) for r in oat_records])
        for k in ("St", "Co", "D", "rho_s", "W", "N")
    }
    n_f = np.array([float(r["n_f_min"]) for r in oat_records])
    held = {k: np.isclose(cols[k], SWEEP_CASE[k], rtol=1e-9, atol=1e-12) for k in cols}
    usable = (n_f > OAT_CAP_FLOCS) & (n_f < cols["N"])
    y_all = np.log(cols["N"] / n_f)

    def phi_of(N, D):  # the sweeps' box: phi = pi N D^2 / 24 (validation.PAPER_CASE)
        return math.pi * N * D * D / 24.0

    def law_at(col: str, values) -> np.ndarray:
        pts = {k: np.full(len(values), float(v)) for k, v in {**PAPER_CASE, "W": 0.0}.items()}
        if col == "N":
            pts["phi"] = np.array([phi_of(n, SWEEP_CASE["D"]) for n in values])
        else:
            pts[col] = np.asarray(values, dtype=float)
            if col == "D":  # N held: phi moves with D
                pts["phi"] = np.array([phi_of(SWEEP_CASE["N"], d) for d in values])
        logs = logs_of(pts)
        lv = (
            law.surrogate.log_n_max(logs)
            if law.surrogate is not None
            else law.n_max.log_value(logs)
        )
        return np.asarray(lv, dtype=float)

    def ln_x(col: str, v) -> np.ndarray:
        return np.log1p(np.asarray(v, float)) if col == "W" else np.log(np.asarray(v, float))

    raw: dict[str, tuple[float, np.ndarray, float, list[float]]] = {}
    for name, col in (
        ("St", "St"),
        ("Co", "Co"),
        ("D", "D"),
        ("phi", "N"),
        ("rho_s", "rho_s"),
        ("W1", "W"),
    ):
        m = usable.copy()
        for k in held:
            if k != col:
                m &= held[k]
        x, y = cols[col][m], y_all[m]
        values = np.unique(x)
        i = int(np.argmin(np.abs(values - SWEEP_CASE[col])))
        lo, hi = (max(i - 1, 0), min(i + 1, values.size - 1))
        pair = [float(values[lo]), float(values[hi])]
        span = float(ln_x(col, pair[1]) - ln_x(col, pair[0]))
        groups = [y[x == pair[0]], y[x == pair[1]]]
        value = float(groups[1].mean() - groups[0].mean()) / span
        boots = np.array(
            [
                (
                    rng.choice(groups[1], groups[1].size).mean()
                    - rng.choice(groups[0], groups[0].size).mean()
                )
                / span
                for _ in range(n_boot)
            ]
        )
        lv = law_at(col, pair)
        raw[name] = (value, boots, float(lv[1] - lv[0]) / span, pair)
    out: dict[str, dict[str, Any]] = {}
    for name, (value, boots, law_slope, pair) in raw.items():
        if name == "D":
            value = value - 2.0 * raw["phi"][0]
            boots = boots - 2.0 * raw["phi"][1]
            law_slope = law_slope - 2.0 * raw["phi"][2]
        ci = [float(v) for v in np.percentile(boots, [2.5, 97.5])]
        out[name] = {
            "sweep": value,
            "ci": ci,
            "law": law_slope,
            "between": pair,
            "inside": bool(ci[0] <= law_slope <= ci[1]),
        }
    return out
