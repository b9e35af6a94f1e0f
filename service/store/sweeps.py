"""A sweep's results as a table: one row per design point, seeds aggregated.

docs/api.md "Sweep results". :func:`sweep_table` groups a sweep's children
by their scene without the seed (a design point), and gives per point the
ensemble mean and seed spread of N_f,min, b, t_char, the fit's asymptote
N_f,asymptote and the equilibrium estimate N_f,eq (:func:`floclab.engine.analysis.observables.ensemble`
statistics: mean, std with ddof 1, standard error, min, max, n), how many of
its runs the fit flags as unsettled, how many reached their continuation cap
unsettled (``capped``) and how many have a censored b. Children that failed or were dismissed are listed with their
message, never dropped; children still queued or running are counted.
:func:`table_csv` flattens the points for a spreadsheet; :func:`sweep_records`
gives the per-run records for law fits and plots.

Everything returned is JSON-safe (no NaN: an undetermined value is None).
"""

from __future__ import annotations

import csv
import io
import json
import math
from typing import Any

from floclab.engine.campaign.design import UNSETTLED_THRESHOLD, record_of

#: the observables of a point, in table order
OBSERVABLES = ("n_f_min", "b", "t_char", "n_f_asymptote", "n_f_eq")
#: statistics of each observable in the CSV
STATS = ("mean", "std", "sem", "min", "max", "n")


class NotASweep(ValueError):
    """The job is not a sweep parent (the API answers 404 for its table)."""


def _point_key(inputs: dict) -> str:
    return json.dumps({k: v for k, v in inputs.items() if k != "seed"}, sort_keys=True)


def _unsettled(summary: dict) -> bool:
    if "settled" in summary:
        return not bool(summary["settled"])
    fit = summary.get("fit") or {}
    return float(fit.get("unsettled") or 0.0) > UNSETTLED_THRESHOLD


def _spread(values: list[float]) -> dict[str, Any]:
    from floclab.engine.analysis.observables import spread

    return {k: (v if v is None or math.isfinite(v) else None) for k, v in spread(values).items()}


def _children(store, parent_id: str) -> list:
    parent = store.get(parent_id)
    if parent is None:
        from floclab.service.store.records import JobNotFound

        raise JobNotFound(parent_id)
    if parent.process != "sweep":
        raise NotASweep(f"job {parent_id} is a {parent.process} job, not a sweep: no table")
    return store.children(parent_id)


def sweep_records(store, parent_id: str) -> list[dict]:
    """Per-run records of a sweep's successful children, in submission order.

    Each is engine.analysis.summarize's ``record`` (St, Co, D, phi, rho_s,
    W, N, n_f_min, b, seed) plus job_id, t_char (None: undefined),
    unsettled (bool: the fit flags the run), unsettled_excess [flocs], the
    estimate's diagnostics (engine.campaign.design.record_of), capped (the run
    reached its continuation cap unsettled), particle_steps and wall_s (the
    run's wall time, when its stats have it). Runs without a fit (too short)
    are left out; :func:`sweep_table` counts them.
    """
    out = []
    for child in _children(store, parent_id):
        if child.status != "successful":
            continue
        summary = (child.outputs or {}).get("summary") or {}
        if "record" not in summary:
            continue
        rec = record_of(summary, job_id=child.id)
        stats = (child.outputs or {}).get("stats") or {}
        rec["wall_s"] = stats.get("wall_seconds")
        if rec.get("particle_steps") is None and stats.get("steps") is not None:
            rec["particle_steps"] = int(stats["steps"]) * int(rec["N"])
        out.append(rec)
    return out


def sweep_table(store, parent_id: str) -> dict[str, Any]:
    """The table of a sweep's design points (module docstring), JSON-safe.

    ``{"parent", "varied", "points": [{"inputs", "n_runs", "seeds", "n_f_min",
    "b", "t_char" (with "undefined"), "n_f_asymptote", "unsettled", "capped",
    "b_censored", "job_ids"}], "failed":
    [{"job_id", "status", "message", "inputs"}], "counts", "no_fit"}``.
    ``varied`` names the scene fields that differ between points; ``inputs``
    are a point's scene fields without the seed. Points are in the order of
    their first run (the sweep's design order). Raises JobNotFound or
    NotASweep.
    """
    children = _children(store, parent_id)
    groups: dict[str, dict[str, Any]] = {}
    failed, no_fit = [], []
    counts: dict[str, int] = {}
    for child in children:
        counts[child.status] = counts.get(child.status, 0) + 1
        key = _point_key(child.inputs)
        group = groups.setdefault(
            key,
            {"inputs": {k: v for k, v in child.inputs.items() if k != "seed"}, "runs": []},
        )
        if child.status in ("failed", "dismissed"):
            failed.append(
                {
                    "job_id": child.id,
                    "status": child.status,
                    "message": child.message,
                    "inputs": child.inputs,
                }
            )
            continue
        if child.status != "successful":
            continue
        summary = (child.outputs or {}).get("summary") or {}
        if "record" not in summary:
            no_fit.append({"job_id": child.id, "message": summary.get("error")})
            continue
        group["runs"].append((child, summary))
    points = []
    for group in groups.values():
        runs = group["runs"]
        t_chars = [s.get("t_char") for _, s in runs]
        point = {
            "inputs": group["inputs"],
            "n_runs": len(runs),
            "seeds": [c.inputs.get("seed") for c, _ in runs],
            "n_f_min": _spread([s["n_f_min"] for _, s in runs]),
            "b": _spread([s["b"] for _, s in runs]),
            "t_char": {
                **_spread([t for t in t_chars if t is not None]),
                "undefined": sum(1 for t in t_chars if t is None),
            },
            "n_f_asymptote": _spread(
                [s["n_f_asymptote"] for _, s in runs if s.get("n_f_asymptote") is not None]
            ),
            # the equilibrium estimate (engine.analysis.observables: a capped run's last
            # quarter); summaries of estimator 2 have none
            "n_f_eq": _spread([s["n_f_eq"] for _, s in runs if s.get("n_f_eq") is not None]),
            "unsettled": sum(1 for _, s in runs if _unsettled(s)),
            "capped": sum(1 for _, s in runs if s.get("capped")),
            "b_censored": sum(1 for _, s in runs if (s.get("fit") or {}).get("b_censored")),
            "job_ids": [c.id for c, _ in runs],
        }
        points.append(point)
    varied = _varied([p["inputs"] for p in points])
    return {
        "parent": parent_id,
        "varied": varied,
        "points": points,
        "failed": failed,
        "no_fit": no_fit,
        "counts": counts,
    }


def _varied(inputs: list[dict]) -> list[str]:
    if not inputs:
        return []
    names: list[str] = []
    for row in inputs:
        for name in row:
            if name not in names:
                names.append(name)
    return [n for n in names if len({json.dumps(row.get(n)) for row in inputs}) > 1]


def table_columns(table: dict[str, Any]) -> list[str]:
    """CSV columns: the point's inputs, n_runs, each observable's statistics, unsettled,
    capped, b_censored."""
    names: list[str] = []
    for point in table["points"]:
        for name in point["inputs"]:
            if name not in names:
                names.append(name)
    cols = names + ["n_runs"]
    for obs in OBSERVABLES:
        cols += [f"{obs}_{s}" for s in STATS]
    return cols + ["t_char_undefined", "unsettled", "capped", "b_censored", "seeds", "job_ids"]


def table_csv(table: dict[str, Any]) -> str:
    """The points of :func:`sweep_table` as CSV text, one row per point.

    Failed or dismissed runs follow as ``#`` comment lines after the table
    (job id, status, message), so the file says what is missing.
    """
    cols = table_columns(table)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
    writer.writeheader()
    for point in table["points"]:
        row: dict[str, Any] = {k: _cell(v) for k, v in point["inputs"].items()}
        row["n_runs"] = point["n_runs"]
        for obs in OBSERVABLES:
            for s in STATS:
                row[f"{obs}_{s}"] = _cell(point[obs].get(s))
        row["t_char_undefined"] = point["t_char"]["undefined"]
        row["unsettled"] = point["unsettled"]
        row["capped"] = point["capped"]
        row["b_censored"] = point["b_censored"]
        row["seeds"] = " ".join(str(s) for s in point["seeds"])
        row["job_ids"] = " ".join(point["job_ids"])
        writer.writerow(row)
    for item in table["failed"]:
        message = (item.get("message") or "").replace("\n", " ")
        buf.write(f"# {item['status']} {item['job_id']}: {message}\n")
    return buf.getvalue()


def _cell(value: Any) -> Any:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (dict, list)):
        return json.dumps(value)
    return value
