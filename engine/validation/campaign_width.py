"""The campaign's floc-size distribution width as a function of the parameters.

docs/model.md §13.2. Every campaign run's summary holds the discrete
log-normal fitted to its floc sizes N_p,local (primaries per floc, a number
distribution pooled over the equilibrium window: engine.analysis.observables
.size_distribution). :func:`rows_from_summaries` takes its width sigma_N with
the run's parameters; engine/data/campaign_widths.csv ships them (written by
``floclab validate --export-widths DATA_DIR``, :func:`write_csv`).

:func:`fit` regresses ln sigma_N on ln St, ln Co, ln D, ln phi, ln rho_s
and ln(1 + W) (least squares over runs), and :func:`cross_validate` holds out
design points (every seed of one parameter set together) in
:data:`FOLDS` folds, beside a constant width, like the law. A floc of N
primaries has D = D_p N^(1/n_f), so the diameters' log-width is sigma_N /
n_f (:func:`diameter_width`): the width a laboratory's D16 and D84 give,
whatever their weighting (a D^k weighting shifts a log-normal's median, not
its width).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from floclab.engine.io.atomic import atomic_path

#: the regressors, in this order: ln St, ln Co, ln D, ln phi, ln rho_s, ln(1 + W)
INPUTS = ("St", "Co", "D", "phi", "rho_s", "W")
FIELDS = (*INPUTS, "N", "seed", "sigma_N", "mu_N", "mean_size", "ks", "n_samples", "n_sizes",
          "job_id")  # fmt: skip
#: a run whose flocs took fewer distinct sizes than this has no width to fit (every
#: particle alone, or the box's particles in one or two flocs: the box sets it)
MIN_SIZES = 4
#: cross-validation folds over design points
FOLDS = 5


def rows_from_summaries(summaries: Iterable[tuple[str, dict]]) -> list[dict[str, Any]]:
    """(job id, run summary) -> one row per run with a fitted log-normal."""
    out = []
    for job_id, summary in summaries:
        rec = summary.get("record") or {}
        ln = (summary.get("size_distribution") or {}).get("lognormal") or {}
        if not rec or ln.get("sigma") is None or not all(k in rec for k in INPUTS):
            continue
        out.append(
            {
                **{k: float(rec[k]) for k in INPUTS},
                "N": int(rec["N"]),
                "seed": int(rec["seed"]),
                "sigma_N": float(ln["sigma"]),
                "mu_N": float(ln["mu"]),
                "mean_size": float(summary["size_distribution"]["mean_size"]),
                "ks": float(ln.get("ks", float("nan"))),
                "n_samples": int(ln.get("n_samples", 0)),
                "n_sizes": int(np.count_nonzero(summary["size_distribution"]["counts"])),
                "job_id": job_id,
            }
        )
    return out


def write_csv(path: str | Path, rows: list[dict[str, Any]], header: dict[str, str]) -> Path:
    """The rows as CSV after ``# key: value`` provenance lines."""
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        for k, v in header.items():
            fh.write(f"# {k}: {v}\n")
        w = csv.DictWriter(fh, fieldnames=FIELDS, lineterminator="\n")
        w.writeheader()
        for r in sorted(rows, key=lambda r: (*(r[k] for k in INPUTS), r["seed"])):
            w.writerow({k: r[k] for k in FIELDS})
    return path


def read_csv(path: str | Path) -> tuple[list[dict[str, Any]], dict[str, str]]:
    """Rows and provenance header of a :func:`write_csv` file."""
    header: dict[str, str] = {}
    with open(path, newline="") as fh:
        lines = []
        for line in fh:
            if line.startswith("# "):
                k, _, v = line[2:].partition(": ")
                header[k] = v.rstrip("\n")
            else:
                lines.append(line)
    rows = []
    for r in csv.DictReader(lines):
        rows.append(
            {
                **{k: float(r[k]) for k in (*INPUTS, "sigma_N", "mu_N", "mean_size", "ks")},
                "N": int(r["N"]),
                "seed": int(r["seed"]),
                "n_samples": int(r["n_samples"]),
                "n_sizes": int(r["n_sizes"]),
                "job_id": r["job_id"],
            }
        )
    return rows, header


def usable(rows: list[dict]) -> list[dict]:
    """The runs with a width to fit: at least :data:`MIN_SIZES` distinct floc sizes."""
    return [r for r in rows if r["n_sizes"] >= MIN_SIZES and r["sigma_N"] > 0]


def _design(x: dict[str, np.ndarray]) -> np.ndarray:
    cols = [np.ones_like(np.asarray(x["St"], dtype=float))]
    for k in INPUTS:
        v = np.asarray(x[k], dtype=float)
        cols.append(np.log1p(v) if k == "W" else np.log(v))
    return np.column_stack(cols)


def _columns(rows: list[dict]) -> dict[str, np.ndarray]:
    return {k: np.array([r[k] for r in rows], dtype=float) for k in INPUTS}


def fit(rows: list[dict]) -> dict[str, Any]:
    """ln sigma_N = beta . (1, ln St, ln Co, ln D, ln phi, ln rho_s, ln(1 + W)) by least
    squares over the runs; {beta, inputs, n_runs, rms_ln, ranges}."""
    if len(rows) <= len(INPUTS) + 1:
        raise ValueError(f"{len(rows)} runs: too few to fit {len(INPUTS) + 1} coefficients")
    X = _design(_columns(rows))
    y = np.log([r["sigma_N"] for r in rows])
    beta, *_ = np.linalg.lstsq(X, y, rcond=None)
    resid = y - X @ beta
    return {
        "beta": beta.tolist(),
        "inputs": ["1", *[f"ln(1+{k})" if k == "W" else f"ln {k}" for k in INPUTS]],
        "n_runs": len(rows),
        "rms_ln": float(np.sqrt(np.mean(resid**2))),
        "sigma_N_geomean": float(np.exp(np.mean(y))),
        "ranges": {
            k: [float(min(r[k] for r in rows)), float(max(r[k] for r in rows))] for k in INPUTS
        },  # fmt: skip
    }


def sigma_N(fitted: dict, dim: dict[str, float]) -> float:
    """The campaign's sigma_N at dimensionless inputs ``dim`` (St, Co, D, phi, rho_s, W)."""
    x = _design({k: np.array([dim[k]]) for k in INPUTS})[0]
    return float(math.exp(float(x @ np.asarray(fitted["beta"]))))


def diameter_width(fitted: dict, dim: dict[str, float], n_f: float) -> float:
    """Log-width of the floc diameters, sigma_N / n_f (D = D_p N^(1/n_f))."""
    return sigma_N(fitted, dim) / n_f


def _point(r: dict) -> tuple:
    return tuple(round(math.log(r[k]) if r[k] > 0 else r[k], 9) for k in INPUTS)


def cross_validate(rows: list[dict], folds: int = FOLDS) -> dict[str, Any]:
    """Held-out design points: rms of ln(sigma_pred / sigma_run) of the fit and of a
    constant (the training runs' geometric mean), fold k holding every k-th point."""
    points = sorted({_point(r) for r in rows})
    fold_of = {p: i % folds for i, p in enumerate(points)}
    err, const = [], []
    for k in range(folds):
        train = [r for r in rows if fold_of[_point(r)] != k]
        test = [r for r in rows if fold_of[_point(r)] == k]
        if not test:
            continue
        f = fit(train)
        c = float(np.mean(np.log([r["sigma_N"] for r in train])))
        for r in test:
            y = math.log(r["sigma_N"])
            err.append(math.log(sigma_N(f, r)) - y)
            const.append(c - y)
    return {
        "folds": folds,
        "n_points": len(points),
        "rms_ln": float(np.sqrt(np.mean(np.square(err)))),
        "constant_rms_ln": float(np.sqrt(np.mean(np.square(const)))),
    }


@lru_cache(maxsize=1)
def shipped() -> dict[str, Any] | None:
    """The fit on the shipped widths with its cross-validation and provenance; None
    when floclab ships none."""
    from floclab.engine.io import shipped as shipped_data

    path = shipped_data.data_path(shipped_data.CAMPAIGN_WIDTHS)
    if not Path(path).exists():
        return None
    every, header = read_csv(path)
    rows = usable(every)
    return {
        **fit(rows),
        "cross_validation": cross_validate(rows),
        "excluded": len(every) - len(rows),
        "excluded_why": f"fewer than {MIN_SIZES} distinct floc sizes (no width to fit)",
        "provenance": header,
    }
