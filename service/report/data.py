"""What the report's pages show, gathered from the job store as plain dicts.

Nothing here renders: each function returns JSON-like data for a template
or arrays for :mod:`.figures`, so the pages can be tested without a browser
and the figures without a server.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from .. import problems, storage
from ..queue import JobRecord, JobStore
from . import figures

#: statuses in the order the report lists them
STATUSES = ("accepted", "running", "successful", "failed", "dismissed")


def _num(x: Any) -> float | None:
    if x is None:
        return None
    try:
        x = float(x)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


# --------------------------------------------------------------------- runs
def run_view(job: JobRecord) -> dict[str, Any]:
    """The run page: its scene, fit results, warnings and which figures exist."""
    outputs = job.outputs or {}
    summary = outputs.get("summary") or {}
    has_fit = "fit" in summary and "size_distribution" in summary
    lognormal = (summary.get("size_distribution") or {}).get("lognormal") or {}
    fit = summary.get("fit") or {}
    binary = job.inputs.get("kind") == "binary"
    # engine.analysis decides what "not settled" means (UNSETTLED_THRESHOLD) and words it;
    # outputs stored before it did carry only the excess, compared here to the same threshold
    from floclab.engine.analysis import UNSETTLED_THRESHOLD  # lazily: scipy is slow to import

    unsettled = None
    if summary.get("settled") is False:
        unsettled = {"message": (summary.get("warnings") or [None])[0]}
    elif "settled" not in summary and (fit.get("unsettled") or 0.0) > UNSETTLED_THRESHOLD:
        unsettled = {"message": None}
    return {
        "binary": binary,
        "has_fit": has_fit,
        "fit_error": summary.get("error"),
        "n_particles": outputs.get("n_particles"),
        "n_frames": outputs.get("n_frames"),
        "fits": [
            ("N_f,int", _num(summary.get("n_f_int"))),
            ("N_f,min", _num(summary.get("n_f_min"))),
            ("b", _num(summary.get("b"))),
            ("t_char", _num(summary.get("t_char"))),
            ("N_max = N / N_f,min", _num(summary.get("n_max"))),
            ("log-normal mu", _num(lognormal.get("mu"))),
            ("log-normal sigma", _num(lognormal.get("sigma"))),
            ("log-normal KS", _num(lognormal.get("ks"))),
        ],
        "unsettled": unsettled,
        "show_binary": binary and job.status == "successful",
    }


def binary_figure(job: JobRecord, data_dir: Path) -> bytes:
    """The gap and force histories of a finished two-particle run, from its H5MD file."""
    if job.status != "successful":
        raise problems.not_found(f"job {job.id} is {job.status}: no trajectory to plot")
    result = storage.read_trajectory(data_dir, job.id)
    if result.forces is None or result.gap is None:
        raise problems.not_found("this run recorded no force histories (not a binary scene)")
    D = float(job.inputs.get("D", 0.1))
    return figures.binary_histories(result.t, result.gap, result.forces, D)


# ------------------------------------------------------------------- sweeps
def run_records(children: list[JobRecord]) -> list[dict[str, Any]]:
    """Per-run law records (engine.analysis.summarize's ``record``) of successful children."""
    out = []
    for child in children:
        if child.status != "successful":
            continue
        summary = (child.outputs or {}).get("summary") or {}
        record = summary.get("record")
        if record is None:
            continue
        out.append({**record, "t_char": summary.get("t_char"), "job_id": child.id})
    return out


def _point_key(inputs: dict) -> str:
    return json.dumps({k: v for k, v in inputs.items() if k != "seed"}, sort_keys=True)


def _mean_sem(values: list[float]) -> tuple[float | None, float | None]:
    if not values:
        return None, None
    mean = sum(values) / len(values)
    if len(values) < 2:
        return mean, None
    var = sum((v - mean) ** 2 for v in values) / (len(values) - 1)
    return mean, math.sqrt(var / len(values))


def points(records: list[dict[str, Any]], children: list[JobRecord]) -> list[dict[str, Any]]:
    """Seed ensembles: one dict per parameter set with means and standard errors."""
    inputs_of = {c.id: c.inputs for c in children}
    groups: dict[str, list[dict]] = {}
    for rec in records:
        groups.setdefault(_point_key(inputs_of[rec["job_id"]]), []).append(rec)
    out = []
    for recs in groups.values():
        first = recs[0]
        n_f_min, n_f_min_sem = _mean_sem([r["n_f_min"] for r in recs])
        b, b_sem = _mean_sem([r["b"] for r in recs])
        t_chars = [r["t_char"] for r in recs if r.get("t_char") is not None]
        t_char, t_char_sem = _mean_sem(t_chars)
        out.append(
            {
                **{k: first[k] for k in ("St", "Co", "D", "phi", "rho_s", "W", "N")},
                "n_runs": len(recs),
                "n_f_min": n_f_min,
                "n_f_min_sem": n_f_min_sem,
                "b": b,
                "b_sem": b_sem,
                "t_char": t_char,
                "t_char_sem": t_char_sem,
                "t_char_undefined": len(recs) - len(t_chars),
            }
        )
    return sorted(out, key=lambda p: (p["Co"], p["St"], p["D"], p["phi"]))


def fit_law_jobs(store: JobStore, sweep_id: str) -> list[JobRecord]:
    """Successful fit-law jobs whose inputs name this sweep, newest first."""
    jobs, _ = store.list(status="successful", process="fit-law", limit=1000)
    return [j for j in jobs if sweep_id in (j.inputs.get("job_ids") or [])]


def sweep_view(store: JobStore, job: JobRecord) -> dict[str, Any]:
    """The sweep page: child counts, ensemble points, failures and the law fits of it."""
    children = store.children(job.id)
    counts = {s: 0 for s in STATUSES}
    for child in children:
        counts[child.status] = counts.get(child.status, 0) + 1
    records = run_records(children)
    failed = [
        {"id": c.id, "status": c.status, "message": c.message}
        for c in children
        if c.status in ("failed", "dismissed")
    ]
    return {
        "n_children": len(children),
        "counts": counts,
        "points": points(records, children),
        "n_records": len(records),
        "failed": failed,
        "fits": fit_law_jobs(store, job.id),
    }


def _paper_body() -> dict:
    from floclab.engine.laws import paper_law

    return paper_law().model_dump(mode="json")


def refit_body(store: JobStore, sweep: JobRecord) -> dict | None:
    """The law body of the newest fit-law on this sweep, or None."""
    fits = fit_law_jobs(store, sweep.id)
    return (fits[0].outputs or {}).get("law") if fits else None


def deviation_figure(store: JobStore, sweep: JobRecord) -> bytes:
    """Law against simulation: the newest refit of this sweep, else the paper's law."""
    from floclab.engine import laws, plots

    records = run_records(store.children(sweep.id))
    if not records:
        raise problems.not_found("this sweep has no finished runs to compare a law with")
    body = refit_body(store, sweep) or _paper_body()
    return plots.plot_law_deviation(laws.FittedLaw.model_validate(body), records)


def compared_laws(store: JobStore, job: JobRecord) -> list[tuple[str, dict]]:
    """(label, law body) to compare: the paper's first, then this job's refit if any."""
    out = [("paper (Zhao et al. 2020)", _paper_body())]
    body = (job.outputs or {}).get("law") if job.process == "fit-law" else refit_body(store, job)
    if body is not None:
        out.append((f"refit ({body.get('n_records') or '?'} runs)", body))
    return out


def calibrated_laws(store: JobStore, job: JobRecord) -> list[dict]:
    """The laboratory series with the paper's law and the classical models calibrated on it."""
    from floclab.engine import calibrate

    results = []
    for model, label in (
        ("paper", "paper's law (a1, a2)"),
        ("winterwerp", "Winterwerp 1998"),
        ("kuprenas", "Kuprenas et al. 2018"),
    ):
        result = calibrate.calibrate({"model": model, "use_lab_data": True})
        results.append({**result, "label": label})
    return results


def law_view(job: JobRecord) -> dict[str, Any]:
    """A fit-law job's law: exponent table beside the paper's, with intervals."""
    body = (job.outputs or {}).get("law") or {}
    paper = _paper_body()
    rows = []
    for part, title in (
        ("n_max", "N_max"),
        ("b_low", "|b|, St <= switch"),
        ("b_high", "|b|, St > switch"),
    ):
        power = body.get(part) or {}
        ci = power.get("exponents_ci") or {}
        for key, label in figures.LAW_INPUT_LABELS.items():
            rows.append(
                {
                    "part": title,
                    "input": label.replace("$", "").replace("\\", ""),
                    "paper": paper[part]["exponents"][key],
                    "value": (power.get("exponents") or {}).get(key),
                    "ci": ci.get(key),
                    "fixed": key in (power.get("fixed") or []),
                }
            )
    return {
        "law_id": (job.outputs or {}).get("law_id"),
        "name": (job.outputs or {}).get("name"),
        "n_runs": (job.outputs or {}).get("n_runs"),
        "deviation": body.get("deviation"),
        "rows": rows,
        "notes": body.get("notes") or [],
        "excluded": len(body.get("excluded") or []),
    }
