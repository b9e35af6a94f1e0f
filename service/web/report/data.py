"""What the report's pages show, gathered from the job store as plain dicts.

Nothing here renders: each function returns JSON-like data for a template
or arrays for :mod:`.figures`, so the pages can be tested without a browser
and the figures without a server.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any

from floclab.service.store import files, sweeps
from floclab.service.store.jobs import JobStore
from floclab.service.store.records import JobRecord
from floclab.service.web import problems
from floclab.service.web.report import figures

log = logging.getLogger(__name__)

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
#: scene fields whose default the engine resolves per scene, and the Scene
#: attribute that holds the value the run used
_RESOLVED_FIELDS = {
    "N": "n_particles",
    "phi": "volume_fraction",
    "T_c": "contact_time",
    "substeps": "steps_per_collision",
    "dt": "time_step",
    "output_interval": "sample_interval",
    "u_in_floor": "approach_speed_floor",
}


def scene_rows(
    inputs: dict[str, Any], stats: dict[str, Any] | None = None
) -> list[tuple[str, Any, str]]:
    """(field, value the run used, where it came from) for every scene field.

    A field the request gave shows as given; one left out (or null) shows the
    value the engine resolves for this scene (N from phi, the default T_c, dt
    and output interval, the approach-speed floor: docs/numerics.md), not a
    bare None. ``stats``: a finished run's own record (its dt and steps);
    where today's defaults resolve to another dt (they have changed between
    releases), the run's dt and steps are shown and the resolved T_c and
    substeps are marked as today's. Inputs the current Scene no longer
    accepts are shown as stored.
    """
    from floclab.engine.dem.scene import Scene

    try:
        scene = Scene.model_validate(inputs)
    except ValueError:  # pydantic's ValidationError: an older schema's job
        return [(key, value, "as stored") for key, value in sorted(inputs.items())]
    run_dt = _num((stats or {}).get("dt"))
    changed = run_dt is not None and not math.isclose(run_dt, scene.time_step, rel_tol=1e-12)
    default = "today's default (this run used another dt)" if changed else "default for this scene"
    rows: list[tuple[str, Any, str]] = []
    for key, value in sorted(scene.model_dump().items()):
        if key == "settle":  # the continuation until settled, with its resolved cap
            if scene.settle is None:
                rows.append((key, "off: a run of fixed length t_end", "default"))
            else:
                resolved = {"t_max": scene.t_max, "every": scene.settle_every}
                if scene.settle.precision is not None:
                    resolved["precision"] = scene.settle.precision
                rows.append((key, resolved, "given"))
            continue
        if inputs.get(key) is not None:  # a sweep's runs spell the unset ones out as null
            rows.append((key, value, "given"))
        elif key == "substeps" and scene.dt is not None:
            rows.append((key, None, "not used: dt given"))
        elif key == "dt" and changed:
            rows.append((key, run_dt, "as the run used"))
        elif key in _RESOLVED_FIELDS:
            rows.append((key, getattr(scene, _RESOLVED_FIELDS[key]), default))
        else:
            rows.append((key, value, "default"))
    steps = (stats or {}).get("steps")
    if isinstance(steps, int):
        rows.append(("time steps", steps, "done"))
    else:
        rows.append(("time steps", scene.n_steps, "planned"))
    return rows


def run_view(job: JobRecord) -> dict[str, Any]:
    """The run page: its scene, fit results, warnings and which figures exist."""
    outputs = job.outputs or {}
    summary = outputs.get("summary") or {}
    has_fit = "fit" in summary and "size_distribution" in summary
    lognormal = (summary.get("size_distribution") or {}).get("lognormal") or {}
    fit = summary.get("fit") or {}
    binary = job.inputs.get("kind") == "binary"
    # engine.analysis.observables decides what "not settled" means (UNSETTLED_THRESHOLD) and words it;
    # outputs stored before it did carry only the excess, compared here to the same threshold
    from floclab.engine.analysis.observables import (
        UNSETTLED_THRESHOLD,  # lazily: scipy is slow to import
    )

    unsettled = None
    if summary.get("settled") is False:
        unsettled = {"message": (summary.get("warnings") or [None])[0]}
    elif "settled" not in summary and (fit.get("unsettled") or 0.0) > UNSETTLED_THRESHOLD:
        unsettled = {"message": None}
    return {
        "binary": binary,
        "scene": scene_rows(job.inputs, outputs.get("stats")),
        "has_fit": has_fit,
        "fit_error": summary.get("error"),
        "n_particles": outputs.get("n_particles"),
        "n_frames": outputs.get("n_frames"),
        "fits": [
            ("N_f,int", _num(summary.get("n_f_int"))),
            ("N_f,min", _num(summary.get("n_f_min"))),
            ("N_f,min s.e.", _num(fit.get("n_f_min_se"))),
            ("N_f,asymptote (free fit)", _num(summary.get("n_f_asymptote"))),
            (
                f"N_f,eq (equilibrium estimate: {summary.get('eq_rule') or 'n/a'})",
                _num(summary.get("n_f_eq")),
            ),
            ("b", _num(summary.get("b"))),
            ("t_char", _num(summary.get("t_char"))),
            ("N_max = N / N_f,min", _num(summary.get("n_max"))),
            ("log-normal mu", _num(lognormal.get("mu"))),
            ("log-normal sigma", _num(lognormal.get("sigma"))),
            ("log-normal KS", _num(lognormal.get("ks"))),
        ],
        "unsettled": unsettled,
        "capped": bool(summary.get("capped")),
        "continuation": _continuation_text(summary.get("continuation")),
        "b_censored": fit.get("b_note") if fit.get("b_censored") else None,
        "show_binary": binary and job.status == "successful",
    }


def _continuation_text(cont: dict[str, Any] | None) -> str | None:
    """One sentence on how far a run with ``settle`` went and why it stopped."""
    if not cont:
        return None
    t_run, t_end, t_max = cont.get("t_run"), cont.get("t_end"), cont.get("t_max")
    if cont.get("capped"):
        return (
            f"continued from t_end = {t_end:g} to its cap t_max = {t_max:g} and still not "
            "settled (capped)"
        )
    if cont.get("continued"):
        return f"continued from t_end = {t_end:g} until settled at t = {t_run:g} (cap {t_max:g})"
    return f"settled by t_end = {t_end:g}: not continued (cap {t_max:g})"


def binary_figure(job: JobRecord, data_dir: Path) -> bytes:
    """The gap and force histories of a finished two-particle run, from its H5MD file."""
    if job.status != "successful":
        raise problems.not_found(f"job {job.id} is {job.status}: no trajectory to plot")
    result = files.read_trajectory(data_dir, job.id)
    if result.forces is None or result.gap is None:
        raise problems.not_found("this run recorded no force histories (not a binary scene)")
    D = float(job.inputs.get("D", 0.1))
    return figures.binary_histories(result.t, result.gap, result.forces, D)


# ------------------------------------------------------------------- sweeps
def _sem(stat: dict[str, Any]) -> float | None:
    """A point's standard error, None for a single run (no spread to show)."""
    return stat["sem"] if (stat.get("n") or 0) > 1 else None


def points(table: dict[str, Any], records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The design points of a sweep table (service.sweeps.sweep_table)
    as flat rows for the page and its figures: the parameters as the engine
    resolved them (N from phi included, from the point's first run record),
    the seed means of N_f,min, b, t_char and their standard errors."""
    record_of = {r["job_id"]: r for r in records}
    out = []
    for point in table["points"]:
        runs = [record_of[i] for i in point["job_ids"] if i in record_of]
        if not runs:
            continue
        first = runs[0]
        out.append(
            {
                **{k: first[k] for k in ("St", "Co", "D", "phi", "rho_s", "W", "N")},
                "n_runs": point["n_runs"],
                "n_f_min": point["n_f_min"]["mean"],
                "n_f_min_sem": _sem(point["n_f_min"]),
                "b": point["b"]["mean"],
                "b_sem": _sem(point["b"]),
                "t_char": point["t_char"]["mean"],
                "t_char_sem": _sem(point["t_char"]),
                "t_char_undefined": point["t_char"]["undefined"],
                "unsettled": point["unsettled"],
                "capped": point.get("capped", 0),
                "b_censored": point.get("b_censored", 0),
            }
        )
    return sorted(out, key=lambda p: (p["Co"], p["St"], p["D"], p["phi"]))


#: the most refits of one sweep a page lists
MAX_FITS = 100


def fit_law_jobs(store: JobStore, sweep_id: str, limit: int = MAX_FITS) -> list[JobRecord]:
    """Successful fit-law jobs whose inputs name this sweep, newest first (at most ``limit``)."""
    return store.fits_of(sweep_id, limit)


def sweep_view(store: JobStore, job: JobRecord) -> dict[str, Any]:
    """The sweep page: child counts, ensemble points, failures and the law fits of it."""
    table = sweeps.sweep_table(store, job.id)
    records = sweeps.sweep_records(store, job.id)
    counts = {s: 0 for s in STATUSES} | table["counts"]
    return {
        "n_children": sum(counts.values()),
        "counts": counts,
        "points": points(table, records),
        "n_records": len(records),
        "n_unsettled": sum(1 for r in records if r.get("unsettled")),
        "n_capped": sum(1 for r in records if r.get("capped")),
        "n_b_censored": sum(1 for r in records if r.get("b_censored")),
        "failed": [
            {"id": f["job_id"], "status": f["status"], "message": f["message"]}
            for f in table["failed"]
        ],
        "fits": fit_law_jobs(store, job.id),
        "comparison": comparison_view(),
    }


def _paper_body() -> dict:
    from floclab.engine.laws import paper_law

    return paper_law().model_dump(mode="json")


def refit_body(store: JobStore, sweep: JobRecord) -> dict | None:
    """The law body of the newest fit-law on this sweep, or None."""
    fits = fit_law_jobs(store, sweep.id, limit=1)
    return (fits[0].outputs or {}).get("law") if fits else None


def deviation_figure(store: JobStore, sweep: JobRecord) -> bytes:
    """Law against simulation: the newest refit of this sweep, else the paper's law."""
    from floclab.engine import laws
    from floclab.engine.plots import figures as engine_figures

    records = sweeps.sweep_records(store, sweep.id)
    if not records:
        raise problems.not_found("this sweep has no finished runs to compare a law with")
    body = refit_body(store, sweep) or _paper_body()
    return engine_figures.plot_law_deviation(laws.FittedLaw.model_validate(body), records)


def _comparison_body(law: dict) -> dict:
    """A law of engine/data/law_comparison.json as a law body the figures read."""
    body: dict[str, Any] = {"id": law["name"]}
    for part, power in law["exponents"].items():
        exps = power["exponents"]
        body[part] = {
            "exponents": {k: v["value"] for k, v in exps.items()},
            "exponents_ci": {k: v["ci"] for k, v in exps.items() if v.get("ci")},
            "fixed": [k for k, v in exps.items() if v.get("fixed")],
            "source": "refit" if law["name"] != "paper" else "paper",
        }
    return body


def shipped_comparison() -> dict:
    """The shipped campaign's law comparison (paper, one-at-a-time, hypercube, floclab)."""
    from floclab.engine.io import shipped

    return shipped.load_json(shipped.COMPARISON)


def compared_laws(store: JobStore, job: JobRecord) -> list[tuple[str, dict]]:
    """(label, law body) to compare, the paper's first.

    A sweep's page shows the laws of the shipped campaign's comparison
    (paper, one-at-a-time, hypercube refit, floclab's law) and this sweep's
    own refit if there is one; a fit-law page the paper's and its own.
    """
    if job.process == "fit-law":
        out = [("paper (Zhao et al. 2020)", _paper_body())]
        body = (job.outputs or {}).get("law")
        if body is not None:
            out.append((f"this fit ({body.get('n_records') or '?'} runs)", body))
        return out
    out = shipped_laws()
    refit = refit_body(store, job)
    if refit is not None:
        out.append((f"refit of this sweep ({refit.get('n_records') or '?'} runs)", refit))
    return out


def shipped_laws() -> list[tuple[str, dict]]:
    """(label, law body) of the shipped campaign's comparison: paper, one-at-a-time,
    hypercube refit, floclab's law."""
    comparison = shipped_comparison()
    n = comparison.get("n_records")
    out = [
        (law["name"] if law["name"] != "paper" else "paper (Zhao et al. 2020)",
         _comparison_body(law))
        for law in comparison["laws"]
    ]  # fmt: skip
    return [(label if label.startswith("paper") else f"{label} (campaign, {n} runs)", body)
            for label, body in out]  # fmt: skip


def comparison_view() -> dict[str, Any]:
    """Each shipped law's fitting deviation on the campaign, for the sweep page's table."""
    comparison = shipped_comparison()
    rows = []
    for law in comparison["laws"]:
        dev = law.get("deviation") or {}
        rows.append(
            {
                "name": law["name"],
                "description": law.get("description", ""),
                "n_max": (dev.get("N_max") or {}).get("share_within_30pct"),
                "n_max_runs": (dev.get("N_max") or {}).get("n_runs"),
                "b": (dev.get("b") or {}).get("share_within_30pct"),
                "b_runs": (dev.get("b") or {}).get("n_runs"),
            }
        )
    return {"rows": rows, "n_records": comparison.get("n_records"),
            "provenance": comparison.get("provenance", {})}  # fmt: skip


#: the stored default calibrations on the laboratory series, in the order drawn
LAB_CALIBRATIONS = (
    ("lab-paper", "paper's law"),
    ("lab-floclab", "floclab's law"),
    ("lab-winterwerp", "Winterwerp 1998"),
    ("lab-kuprenas", "Kuprenas et al. 2018"),
)


def calibrated_laws(store: JobStore, job: JobRecord) -> list[dict]:
    """Both laws and the classical models calibrated on the laboratory series.

    The paper's law, floclab's law and the two classical models are the
    stored default calibrations (``GET /calibrations``, fitted when the
    shipped law was made; a store without them is a server fault). A page
    with a law of its own (a fit-law job's, a sweep's newest refit) adds
    that law, its a1 and a2 fitted here on the same series (``floclab bench
    laws`` times a calibration).
    """
    results = []
    for cal_id, label in LAB_CALIBRATIONS:
        record = store.calibrations.get(cal_id)
        if record is None:
            raise RuntimeError(f"calibration {cal_id!r} is missing from the store")
        results.append({**record["result"], "label": label})
    if job.process == "fit-law":
        own, label = (job.outputs or {}).get("law"), "this fit's law"
    else:
        own, label = refit_body(store, job), "this sweep's refit"
    if own is not None:
        try:
            result = lab_calibration(own)
        except (ValueError, ArithmeticError) as exc:  # LinAlgError is a ValueError
            # a law this version cannot evaluate (an older schema's body) or fit:
            # the defaults are still worth a figure; the page's log says why
            log.warning("report: %s not calibrated on the lab series: %s", label, exc)
        else:
            converged = "" if result.get("success") else ", not converged"
            results.append({**result, "label": label + converged})
    return results


def lab_calibration(law_body: dict) -> dict:
    """a1, a2 of a fitted law (its JSON body) on the laboratory series, as the
    defaults were fitted (``floclab calibrate --lab-data``)."""
    from floclab.engine import laws
    from floclab.engine.calibration.fit import calibrate

    law = laws.FittedLaw.model_validate(law_body)
    return calibrate({"model": "paper", "law": law.id, "use_lab_data": True}, law=law)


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


def _width_words(w: dict) -> str:
    """Which log-normal width a validation used, in words."""
    source = w.get("source")
    if source == "campaign":
        camp = w.get("campaign") or {}
        return (
            f"the campaign's, sigma_N / n_f over {camp.get('n_runs')} runs, off the "
            f"laboratories' widths by a median |ln| {w.get('campaign_median_abs_ln', 0):.3f}"
        )
    if source in ("terms", "constant"):
        key = "median_abs_ln" if source == "terms" else "constant_median_abs_ln"
        return f"the laboratories' own ({source}), held out by series: median |ln| {w[key]:.3f}"
    return "none recorded"


def validation_view(job: JobRecord) -> dict[str, Any]:
    """A validate job's page: error rows per model and scheme, slopes, verdict."""
    from floclab.engine.validation.table import SCHEMES

    out = job.outputs or {}
    rows = []
    for res in (out.get("models") or {}).values():
        for key, label in SCHEMES:
            sch = res["schemes"].get(key)
            if sch is None:
                continue
            s = sch["summary"]
            rows.append(
                {
                    "label": res["label"],
                    "scheme": label,
                    "n": s["n_series"],
                    "D05": s.get("D05_median_abs_ln"),
                    "D16": s["D16_median_abs_ln"],
                    "D50": s["D50_median_abs_ln"],
                    "D84": s["D84_median_abs_ln"],
                    "D95": s.get("D95_median_abs_ln"),
                    "rms": s["rms_um_median"],
                }
            )

    def fmt(d):
        if not d:
            return "–"
        return f"{d['value']:+.3f} [{d['interval'][0]:+.3f}, {d['interval'][1]:+.3f}]"

    ms = out.get("measured_slopes") or {}
    slopes = [{"who": "measured (95 %)", "G": fmt(ms.get("G")), "c": fmt(ms.get("c"))}]
    for res in (out.get("models") or {}).values():
        imp = res.get("implied_slopes") or {}
        slopes.append({"who": res["label"], "G": fmt(imp.get("G")), "c": fmt(imp.get("c"))})
    return {
        "rows": rows,
        "slopes": slopes,
        "verdict": out.get("verdict") or [],
        "width": _width_words(out.get("width") or {}),
        "table": out.get("table", ""),
        "n_series": len(out.get("series") or []),
        "n_compared": len(out.get("compared") or []),
        "n_prior": len(out.get("shown_only") or []),
    }
