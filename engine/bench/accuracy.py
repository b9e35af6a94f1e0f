"""`floclab bench accuracy`: work-precision study of the engine's numerics.

Cost (wall and CPU seconds per run, particle-steps) against the error of the
observables, over the two numerical parameters of a run: the contact
duration T_c (as T_c / D) and the steps per collision (``substeps``,
dt = T_c / substeps), for the paper case and six corners of the paper's
Table 1 (:data:`CASES`), t_end = 200.

Chaotic runs are compared as statistics: for each case and setting the mean
and standard error over seeds of N_f,min, b and t_char (engine/analysis/observables.py
fit_nf, docs/model.md §8), against the same statistics at a fine reference
setting (:data:`REFERENCE`, T_c = 0.02 D with 20 steps per collision). The
reference is justified by a finer setting (:data:`FINER`, T_c = 0.01 D,
20 steps) that must agree with it within the standard errors. The error
of a setting is its bias, mean - reference mean, with the standard error
of that difference sqrt(se^2 + se_ref^2); a setting that raises a
SimulationError (overlap beyond the bound, non-finite state) is recorded as
unstable, one that the scene refuses (dt above the explicit tangential
lubrication limit) as refused.

Every run is one line of a JSON-lines file (``--out``), written as soon as
the run ends: an interrupted study resumes where it stopped, and the table
and the plot are regenerated from the file alone with ``--from FILE``.

Also two two-particle scenes (``--pairs``: the binary scene of
docs/model.md §7.2 and a head-on impact): the error of the gap history against a converged
reference (substeps = 640) versus dt at fixed T_c; before it, the binary scene at
its own defaults refined in dt (:mod:`.pairs`, the cheap-scene rule), and with
``--floc-gaps`` the gaps of the bonded pairs inside an ensemble's flocs against dt.

Cost: a run costs ~ N t_end substeps / (T_c/D * D) particle-steps, so the
reference (T_c = 0.02 D, 20 steps) costs 4 times the old default
(0.04 D, 10 steps) and the finer check 8 times; most of the cost is at the
dense corner, which is why the documented study ran it with a reduced grid
(its measured CPU time: docs/numerics.md, "The figures behind the kernels'
comments").

Long module: one study whose parts share its cases, settings and record
format: the runs, the statistics against the reference, the trend fits, the
tables and figure, the two-particle check and the campaign-cost sample, each
a section below in that order, used by this one command.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time
from collections import defaultdict
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from floclab.engine.campaign.design import CAMPAIGN_SEEDS
from floclab.engine.dem.scene import SUBSTEPS, TC_OVER_D

#: the paper case (Zhao et al. 2020) and corners of Table 1; N = 50 unless given
PAPER = dict(N=50, D=0.1, St=0.1, Co=5e-4, rho_s=1.0, W=0.0)
CASES: dict[str, dict[str, Any]] = {
    "paper": PAPER,
    "St=0.01,Co=2.5e-3": {**PAPER, "St": 0.01, "Co": 2.5e-3},
    "St=9,Co=2.5e-3": {**PAPER, "St": 9.0, "Co": 2.5e-3},
    "Co=1.5e-4": {**PAPER, "Co": 1.5e-4},
    "Co=2.5e-2": {**PAPER, "Co": 2.5e-2},
    "D=0.04,phi=0.09": {**{k: v for k, v in PAPER.items() if k != "N"}, "D": 0.04, "phi": 0.09},
    "rho_s=3,W=2": {**PAPER, "rho_s": 3.0, "W": 2.0},
}

#: (T_c / D, substeps) settings of the main pass
TC_SWEEP = [(a, 10) for a in (0.04, 0.08, 0.16, 0.32)]
SUBSTEP_SWEEP = [(0.04, s) for s in (4, 6)] + [(0.08, s) for s in (4, 6)]
SUBSTEP_SWEEP += [(0.16, s) for s in (4, 6, 20, 40)] + [(0.32, s) for s in (4, 6)]
REFERENCE = (0.02, 20)
FINER = (0.01, 20)
#: the default at the N = 50 corners (engine/dem/scene.py default_numerics caps T_c
#: at tc_ceiling(D) D: 0.075 D at D = 0.1); default_setting(case) is each case's
DEFAULT = (TC_OVER_D, SUBSTEPS)
OLD_DEFAULT = (0.04, 10)
MAIN_GRID = sorted(set(TC_SWEEP + SUBSTEP_SWEEP + [REFERENCE, DEFAULT]))

OBSERVABLES = ("n_f_min", "b", "t_char")
T_END = 200.0


# ------------------------------------------------------------------ runs
def default_setting(case: str) -> tuple[float, int]:
    """(T_c / D, substeps) of the engine's default rule for a case, as its
    Scene resolves them: tc_ceiling(D) D, or shorter where the overlap rule
    binds (Co = 2.5e-2), and more steps where the explicit lubrication's
    accuracy margin needs them (St = 0.01)."""
    from floclab.engine.dem.scene import Scene

    scene = Scene(**CASES[case])
    return round(scene.contact_time / scene.D, 6), scene.steps_per_collision


def scene_fields(case: str, tc_over_d: float, substeps: int, seed: int, t_end: float) -> dict:
    kw = dict(CASES[case])
    return {
        **kw,
        "T_c": tc_over_d * kw["D"],
        "substeps": int(substeps),
        "seed": seed,
        "t_end": t_end,
    }


def run_one(task: tuple[str, float, int, int, float]) -> dict:
    """One run of the study: its observables and cost, or how it failed."""
    from floclab.engine.analysis.observables import fit_nf
    from floclab.engine.dem.errors import SimulationError
    from floclab.engine.dem.runner import simulate
    from floclab.engine.dem.scene import Scene

    case, a, sub, seed, t_end = task
    rec: dict[str, Any] = {"case": case, "tc_over_d": a, "substeps": sub, "seed": seed}
    rec["t_end"] = t_end
    try:
        scene = Scene(**scene_fields(case, a, sub, seed, t_end))
    except ValueError as exc:
        rec.update(status="refused", error=str(exc).splitlines()[-1][:300])
        return rec
    rec["N"] = scene.n_particles
    rec["dt"] = scene.time_step
    cpu0, wall0 = time.process_time(), time.perf_counter()
    try:
        r = simulate(scene)
    except SimulationError as exc:
        rec.update(status="unstable", error=str(exc)[:300])
        rec["cpu_seconds"] = time.process_time() - cpu0
        rec["wall_seconds"] = time.perf_counter() - wall0
        return rec
    rec["cpu_seconds"] = time.process_time() - cpu0
    rec["wall_seconds"] = time.perf_counter() - wall0
    fit = fit_nf(r.t, r.n_f, scene.n_particles)
    rec.update(
        status="ok",
        steps=int(r.stats["steps"]),
        particle_steps=int(r.stats["steps"]) * scene.n_particles,
        max_overlap=r.stats["max_overlap"],
        n_f_int=fit.n_f_int,
        n_f_min=fit.n_f_min,
        b=fit.b,
        t_char=fit.t_char,
        unsettled=fit.unsettled,
        n_f=[int(v) for v in r.n_f],
    )
    return rec


def estimated_cost(task: tuple[str, float, int, int, float]) -> float:
    """Particle-steps of a task (for ordering the work, largest first)."""
    case, a, sub, _, t_end = task
    kw = CASES[case]
    n = kw.get("N") or 6 * kw["phi"] * 4 / (math.pi * kw["D"] ** 2)
    return n * t_end * sub / (a * kw["D"])


def load(path: Path) -> list[dict]:
    """The runs of a JSON-lines file (gzip-compressed if it ends in .gz)."""
    if not path.exists():
        return []
    if path.suffix == ".gz":
        import gzip

        text = gzip.decompress(path.read_bytes()).decode()
    else:
        text = path.read_text()
    out = []
    for line in text.splitlines():
        if line.strip():
            out.append(json.loads(line))
    return out


def run_study(
    tasks: list[tuple[str, float, int, int, float]], out: Path, jobs: int = 2, log=sys.stderr
) -> list[dict]:
    """Run the tasks not yet in ``out`` (largest first) on ``jobs`` processes."""
    import multiprocessing as mp

    done = {(r["case"], r["tc_over_d"], r["substeps"], r["seed"], r["t_end"]) for r in load(out)}
    todo = [t for t in tasks if t not in done]
    # phases in the given order; within a phase the costliest first, for balance
    print(f"{len(todo)} runs to do ({len(tasks) - len(todo)} already in {out})", file=log)
    t0 = time.perf_counter()
    with out.open("a") as fh:
        if jobs <= 1:
            results: Iterable[dict] = map(run_one, todo)
            for k, rec in enumerate(results, 1):
                fh.write(json.dumps(rec) + "\n")
                fh.flush()
                _log_run(log, k, len(todo), rec, t0)
        else:
            with mp.get_context("spawn").Pool(min(jobs, 2), initializer=_warm) as pool:
                for k, rec in enumerate(pool.imap_unordered(run_one, todo), 1):
                    fh.write(json.dumps(rec) + "\n")
                    fh.flush()
                    _log_run(log, k, len(todo), rec, t0)
    return load(out)


def _warm() -> None:
    """Compile or load the kernels before timing anything in a worker."""
    from floclab.engine.dem.runner import warm_up

    warm_up()


def _log_run(log, k: int, total: int, rec: dict, t0: float) -> None:
    extra = (
        f"{rec.get('cpu_seconds', 0):.1f} cpu-s N_f,min={rec['n_f_min']:.2f}"
        if rec["status"] == "ok"
        else rec.get("error", "")[:120]
    )
    print(
        f"[{k}/{total} {time.perf_counter() - t0:6.0f}s] {rec['case']} "
        f"T_c/D={rec['tc_over_d']} sub={rec['substeps']} seed={rec['seed']}: "
        f"{rec['status']} {extra}",
        file=log,
        flush=True,
    )


def make_tasks(
    cases: Sequence[str],
    grid: Sequence[tuple[float, int] | None],
    seeds: int,
    t_end: float,
) -> list[tuple[str, float, int, int, float]]:
    """Runs of every case at every setting; a setting None stands for each
    case's default (default_setting)."""
    tasks = {
        (c, *(default_setting(c) if g is None else g), seed, t_end)
        for c in cases
        for g in grid
        for seed in range(seeds)
    }
    return sorted(tasks, key=estimated_cost, reverse=True)


# -------------------------------------------------------------- statistics
def _mean_se(values: list[float]) -> tuple[float | None, float | None]:
    if not values:
        return None, None
    if len(values) == 1:
        return values[0], None
    return statistics.fmean(values), statistics.stdev(values) / math.sqrt(len(values))


def aggregate(records: list[dict], t_end: float = T_END) -> dict:
    """Per (case, T_c/D, substeps): runs, failures, mean/se of each observable, cost."""
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in records:
        if r.get("t_end", T_END) == t_end:
            groups[(r["case"], r["tc_over_d"], r["substeps"])].append(r)
    out: dict[tuple, dict] = {}
    for key, runs in groups.items():
        ok = [r for r in runs if r["status"] == "ok"]
        g: dict[str, Any] = {
            "runs": len(runs),
            "ok": len(ok),
            "status": "ok"
            if len(ok) == len(runs)
            else runs[0]["status"]
            if not ok
            else "partly unstable",
            "errors": sorted({r.get("error", "")[:100] for r in runs if r["status"] != "ok"}),
        }
        for obs in OBSERVABLES:
            vals = [r[obs] for r in ok if r[obs] is not None]
            g[obs] = _mean_se(vals)
            g[obs + "_n"] = len(vals)
            g[obs + "_by_seed"] = {r["seed"]: r[obs] for r in ok if r[obs] is not None}
        if ok:
            g["cpu_seconds"] = statistics.median(r["cpu_seconds"] for r in ok)
            g["wall_seconds"] = statistics.median(r["wall_seconds"] for r in ok)
            g["particle_steps"] = statistics.fmean(r["particle_steps"] for r in ok)
            g["max_overlap"] = max(r["max_overlap"] for r in ok)
            g["dt"] = ok[0]["dt"]
        out[key] = g
    return out


def compare(agg: dict, reference: tuple[float, int] = REFERENCE) -> dict:
    """Bias of every setting against the reference of its case, per observable.

    Both sides over the seeds they share (the same initial placements): a
    setting run on seeds 0-4 is compared with the reference's seeds 0-4 even
    where the reference ran more. The placement's mark on the observables
    outlasts the chaos of a run (at the paper case seeds 0-4 sit 0.3 flocs
    of N_f,min below seeds 0-14 at every setting), so set against a
    reference over other seeds a setting would show that offset as a bias.
    For each observable: (delta, sigma, se_ref, ref_mean, seeds) with delta =
    mean - reference mean and sigma = sqrt(se^2 + se_ref^2) over those seeds,
    or None when they share none (t_char undefined in a run leaves it out).
    """
    out = {}
    for (case, a, s), g in agg.items():
        ref = agg.get((case, *reference))
        cmp_: dict[str, Any] = {}
        for obs in OBSERVABLES:
            mine = g[obs + "_by_seed"]
            theirs = ref[obs + "_by_seed"] if ref is not None else {}
            common = sorted(set(mine) & set(theirs))
            if not common:
                cmp_[obs] = None
                continue
            m, se = _mean_se([mine[k] for k in common])
            m_ref, se_ref = _mean_se([theirs[k] for k in common])
            assert m is not None and m_ref is not None
            se_ref = se_ref or 0.0
            cmp_[obs] = (m - m_ref, math.hypot(se or 0.0, se_ref), se_ref, m_ref, len(common))
        out[(case, a, s)] = cmp_
    return out


def common_seeds(records: list[dict]) -> list[dict]:
    """The records of the seeds that every setting of a case ran.

    The grid runs seeds 0-4; the default and the reference may have more at
    some cases. Tables across settings, trend fits and the plot use the
    shared seeds only, so that each setting stands on the same placements.
    """
    seeds: dict[tuple, set] = defaultdict(set)
    for r in records:
        seeds[(r["case"], r["tc_over_d"], r["substeps"], r.get("t_end", T_END))].add(r["seed"])
    shared: dict[tuple, set] = {}
    for (case, _, _, t_end), ss in seeds.items():
        key = (case, t_end)
        shared[key] = ss if key not in shared else shared[key] & ss
    return [r for r in records if r["seed"] in shared[(r["case"], r.get("t_end", T_END))]]


def accepted(g: dict, c: dict, ref: dict | None, z: float = 1.0) -> bool:
    """A setting passes at a case when every run completed and every
    observable's bias is below z combined standard errors (t_char: defined in
    the same runs as at the reference, or undefined in all of both)."""
    if g["status"] != "ok" or ref is None:
        return False
    for obs in OBSERVABLES:
        if c[obs] is None:
            if (g[obs + "_n"] == 0) != (ref[obs + "_n"] == 0):
                return False
            continue
        delta, sigma = c[obs][:2]
        if abs(delta) > z * sigma:
            return False
    return True


# ------------------------------------------------------------------- trends
def trend_fit(agg: dict, case: str, obs: str) -> dict | None:
    """Weighted least squares of O(T_c/D, substeps) = O0 + alpha T_c/D + beta / substeps.

    Over every setting of the case whose runs all completed (weights 1 / se^2,
    se floored at a tenth of the median se so that a setting with identical
    seeds does not take all the weight). The T_c term is the model's softness
    (a first-order effect of the contact duration), the 1/substeps term the
    collision's resolution (the scheme is first order with the full model,
    tests/engine/dem/test_convergence.py). The covariance is scaled by
    max(1, chi2/dof), so scatter beyond the error bars widens the band.
    Returns O0, alpha, beta, their covariance, chi2/dof and the settings used.
    """
    import numpy as np

    rows = [
        (a, sub, g[obs][0], g[obs][1])
        for (c, a, sub), g in agg.items()
        if c == case
        and g["status"] == "ok"
        and g[obs][0] is not None
        and g[obs][1] is not None
        and g[obs + "_n"] == g["ok"]
    ]
    if len(rows) < 4:
        return None
    a, sub, m, se = (np.array(v, dtype=float) for v in zip(*rows))
    floor = max(0.1 * float(np.median(se)), 1e-12)
    w = 1.0 / np.maximum(se, floor)
    X = np.column_stack([np.ones_like(a), a, 1.0 / sub])
    coef, *_ = np.linalg.lstsq(X * w[:, None], m * w, rcond=None)
    resid = (m - X @ coef) * w
    dof = len(rows) - 3
    chi2 = float(resid @ resid) / dof if dof > 0 else float("nan")
    cov = np.linalg.inv((X * w[:, None]).T @ (X * w[:, None])) * max(1.0, chi2 if dof else 1.0)
    return {"coef": coef, "cov": cov, "chi2_dof": chi2, "n": len(rows)}


def trend_bias(fit: dict, tc_over_d: float, substeps: float) -> tuple[float, float]:
    """Bias against the converged limit (T_c -> 0, substeps -> inf) and its
    standard error, from :func:`trend_fit`."""
    import numpy as np

    j = np.array([0.0, tc_over_d, 1.0 / substeps])
    return float(j @ fit["coef"]), float(np.sqrt(j @ fit["cov"] @ j))


def _seed_se(agg: dict, case: str, obs: str) -> float | None:
    """The seed-to-seed standard error of an observable at a case: the
    median over its settings (5 seeds each, so one figure for all)."""
    ses = [
        g[obs][1]
        for (c, _, _), g in agg.items()
        if c == case and g["status"] == "ok" and g[obs][1] is not None
    ]
    return statistics.median(ses) if ses else None


def format_trends(
    records: list[dict], candidates: Sequence[tuple[float, float] | None], t_end=T_END
):
    """The fitted trends per case and observable, and the bias of each
    candidate setting (None: each case's default) against the converged
    limit in units of the seed SE (over the seeds every setting ran,
    :func:`common_seeds`)."""
    agg = aggregate(common_seeds(records), t_end)
    lines = [
        "trend fits O = O0 + alpha T_c/D + beta/substeps (weighted, all stable settings); "
        "bias of candidates (T_c/D/substeps) against the converged limit, "
        "as bias +- its error / seed-to-seed SE",
        f"{'case':20s} {'obs':8s} {'O0':>9s} {'alpha':>10s} {'beta':>10s} {'chi2/dof':>8s} "
        f"{'seed SE':>8s} "
        + " ".join(f"{'default' if c is None else f'{c[0]:g}/{c[1]:g}':>18s}" for c in candidates),
    ]
    for case in CASES:
        for obs in OBSERVABLES:
            fit = trend_fit(agg, case, obs)
            se = _seed_se(agg, case, obs)
            if fit is None or se is None:
                continue
            c = fit["coef"]
            cells = []
            for cand in candidates:
                a, sub = default_setting(case) if cand is None else cand
                bias, err = trend_bias(fit, a, sub)
                cells.append(
                    f"{bias / se:+6.2f}+-{err / se:4.2f}" + ("  " if abs(bias) < se else " !")
                )
            lines.append(
                f"{case:20s} {obs:8s} {c[0]:9.4g} {c[1]:10.3g} {c[2]:10.3g} "
                f"{fit['chi2_dof']:8.2f} {se:8.3g} " + " ".join(f"{x:>18s}" for x in cells)
            )
    return "\n".join(lines)


# ------------------------------------------------------------------ output
def format_table(records: list[dict], t_end: float = T_END) -> str:
    agg = aggregate(common_seeds(records), t_end)
    cmp_ = compare(agg)
    lines = [
        f"work-precision study, t_end={t_end:g}; reference T_c/D={REFERENCE[0]}, "
        f"substeps={REFERENCE[1]}; values mean +- standard error over seeds; "
        "d = mean - reference (+- combined standard error); cost: median CPU s per run",
    ]
    header = (
        f"{'T_c/D':>6s} {'sub':>4s} {'dt':>8s} {'runs':>5s} "
        f"{'N_f,min':>13s} {'d N_f,min':>14s} {'b':>16s} {'d b':>17s} "
        f"{'t_char':>12s} {'d t_char':>13s} {'cpu s':>6s} {'Mpst':>7s} {'ovl/D':>6s} pass"
    )
    for case in CASES:
        keys = sorted(k for k in agg if k[0] == case)
        if not keys:
            continue
        lines += ["", f"== {case}: {CASES[case]}", header]
        ref = agg.get((case, *REFERENCE))
        for key in keys:
            g, c = agg[key], cmp_[key]
            _, a, s = key
            if g["ok"] == 0:
                lines.append(
                    f"{a:6g} {s:4d} {'':8s} {g['runs']:5d}  {g['status']}: {g['errors'][0]}"
                )
                continue
            cells = []
            for obs, fmt in (("n_f_min", "{:.2f}"), ("b", "{:.4f}"), ("t_char", "{:.1f}")):
                m, se = g[obs]
                cells.append(
                    "-"
                    if m is None
                    else fmt.format(m) + ("" if se is None else "+-" + fmt.format(se))
                )
                d = c[obs]
                cells.append("-" if d is None else fmt.format(d[0]) + "+-" + fmt.format(d[1]))
            ok = "ref" if key[1:] == REFERENCE else ("yes" if accepted(g, c, ref) else "no")
            if g["status"] != "ok":
                ok += f" ({g['ok']}/{g['runs']} ok)"
            lines.append(
                f"{a:6g} {s:4d} {g['dt']:8.1e} {g['ok']:5d} "
                f"{cells[0]:>13s} {cells[1]:>14s} {cells[2]:>16s} {cells[3]:>17s} "
                f"{cells[4]:>12s} {cells[5]:>13s} {g['cpu_seconds']:6.2f} "
                f"{g['particle_steps'] / 1e6:7.1f} {g['max_overlap']:6.3f} {ok}"
            )
    return "\n".join(lines)


def format_setting(
    records: list[dict], setting: tuple[float, int] | None, t_end: float = T_END
) -> str:
    """One setting at every case (None: each case's default, default_setting):
    the reference's mean +- se and the setting's bias d +- combined se
    (z = d / se), both over the seeds the two share (:func:`compare`; their
    number in the last column), its cost against the reference's, peak
    overlap."""
    agg = aggregate(records, t_end)
    cmp_ = compare(agg)
    defaults = {c: default_setting(c) for c in CASES}
    title = (
        "the default rule (each case's T_c/D:steps as the Scene resolves them: "
        + ", ".join(f"{c} {a:g}:{sub}" for c, (a, sub) in defaults.items() if (a, sub) != DEFAULT)
        + f", else {DEFAULT[0]:g}:{DEFAULT[1]})"
        if setting is None
        else f"T_c/D = {setting[0]:g}, {setting[1]} steps per collision"
    )
    lines = [
        f"{title}, against the reference "
        f"T_c/D = {REFERENCE[0]:g}, {REFERENCE[1]} steps (t_end = {t_end:g}): "
        "reference mean +- se; d = bias +- combined se [z = d/se | r = d/se5, se5 the "
        f"standard error of a {CAMPAIGN_SEEDS}-seed mean]; both over the seeds the two share",
        f"{'case':18s} {'N_f,min ref':>12s} {'d':>16s} {'b ref':>16s} {'d':>22s} "
        f"{'t_char ref':>11s} {'d':>16s} {'cpu s':>6s} {'ref':>6s} {'ovl/D':>6s} seeds",
    ]
    for case in CASES:
        a, sub = defaults[case] if setting is None else setting
        g, ref = agg.get((case, a, sub)), agg.get((case, *REFERENCE))
        if g is None or ref is None:
            continue
        if g["ok"] == 0:
            lines.append(f"{case:18s} {g['status']}: {g['errors'][0]}")
            continue
        cells = []
        n_seeds = 0
        for obs, f in (("n_f_min", "{:.2f}"), ("b", "{:.4f}"), ("t_char", "{:.1f}")):
            d = cmp_[(case, a, sub)][obs]
            if d is None:
                cells += ["-", "-"]
                continue
            delta, sigma, se_ref, m_ref, n = d
            n_seeds = max(n_seeds, n)
            z = delta / sigma if sigma > 0 else 0.0
            # the yardstick: the standard error of a CAMPAIGN_SEEDS-seed mean
            se_point = se_ref * math.sqrt(n / CAMPAIGN_SEEDS)
            r = delta / se_point if se_point > 0 else 0.0
            cells.append(f.format(m_ref) + "+-" + f.format(se_ref))
            cells.append(f.format(delta) + "+-" + f.format(sigma) + f" [{z:+.1f}|{r:+.1f}]")
        lines.append(
            f"{case:18s} {cells[0]:>12s} {cells[1]:>16s} {cells[2]:>16s} {cells[3]:>22s} "
            f"{cells[4]:>11s} {cells[5]:>16s} {g['cpu_seconds']:6.2f} "
            f"{ref['cpu_seconds']:6.2f} {g['max_overlap']:6.3f} {n_seeds:5d}"
            + ("" if g["status"] == "ok" else f" {g['ok']}/{g['runs']} completed")
        )
    return "\n".join(lines)


def plot(records: list[dict], path: Path, t_end: float = T_END) -> None:
    """Cost (CPU s per run; particle-steps) against error (largest |bias| over
    the three observables, in units of its combined standard error), one
    curve per case; unstable settings are not drawn. Over the seeds every
    setting of a case ran (:func:`common_seeds`)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    agg = aggregate(common_seeds(records), t_end)
    cmp_ = compare(agg)
    fig = Figure(figsize=(11, 4.5), dpi=90)
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2)
    for case in CASES:
        pts = []
        for key, g in sorted(agg.items()):
            if key[0] != case or g["status"] != "ok" or key[1:] == REFERENCE:
                continue
            zs = [abs(d[0]) / d[1] for d in cmp_[key].values() if d is not None and d[1] > 0]
            if zs:
                pts.append((max(zs), g["cpu_seconds"], g["particle_steps"], key))
        if not pts:
            continue
        pts.sort(key=lambda p: p[1])
        for ax, k in zip(axes, (1, 2)):
            line = ax.plot([p[0] for p in pts], [p[k] for p in pts], "o", label=case, alpha=0.8)
            for p in pts:
                ax.annotate(
                    f"{p[3][1]:g}/{p[3][2]}",
                    (p[0], p[k]),
                    fontsize=5,
                    color=line[0].get_color(),
                    xytext=(2, 2),
                    textcoords="offset points",
                )
                # the case's default: star; the old default: square
                if p[3][1:] in (default_setting(case), OLD_DEFAULT):
                    marker = "*" if p[3][1:] == default_setting(case) else "s"
                    ax.plot(p[0], p[k], marker, ms=11, mfc="none", mec="k", mew=1.0)
    for ax, label in zip(axes, ("CPU seconds per run", "particle-steps per run")):
        ax.set_xlabel("max |bias| / combined standard error (N_f,min, b, t_char)")
        ax.set_ylabel(label)
        ax.set_yscale("log")
        ax.axvline(1.0, color="k", lw=0.6, ls="--")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=6)
    fig.suptitle(
        f"work-precision, t_end={t_end:g}, labels T_c/D / substeps; reference "
        f"{REFERENCE[0]} / {REFERENCE[1]}; star: each case's default, "
        f"square: the old default {OLD_DEFAULT[0]} / {OLD_DEFAULT[1]}",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path)


# ----------------------------------------------------------- two particles
#: the two-particle scenes: the binary scene of docs/model.md §7.2 (cohesion and
#: lubrication pull the pair from gap lambda/2 to its equilibrium gap, no contact), and a
#: head-on impact at relative speed 1 through lubrication, contact with
#: friction and rebound under cohesion (St = 1, Co = 2.5e-3, offset 0.2 D);
#: sampled every T_c / 2 (pair_study), a whole number of steps at every even substeps
PAIR_SCENES: dict[str, dict[str, Any]] = {
    "binary": dict(kind="binary", t_end=5.0),
    "impact": dict(N=2, D=0.1, St=1.0, Co=2.5e-3, t_end=0.5),
}
IMPACT_START = ([[0.85, 1.0], [1.05, 1.02]], [[0.5, 0.0], [-0.5, 0.0]])


def pair_gap(name: str, **numerics: Any) -> tuple[Any, float, Any]:
    """Gap history (in D), CPU seconds and scene of one two-particle run."""
    import numpy as np
    from floclab.engine.dem.runner import InitialState, simulate
    from floclab.engine.dem.scene import Scene

    scene = Scene(**PAIR_SCENES[name], **numerics)
    initial = InitialState(*IMPACT_START) if name == "impact" else None
    t0 = time.process_time()
    r = simulate(scene, initial=initial)
    return np.asarray(r.gap) / scene.D, time.process_time() - t0, scene


def pair_study(
    substeps: Sequence[int] = (4, 6, 10, 20, 40), tc_over_d: Sequence[float] = (0.04, 0.075)
) -> list[dict]:
    """Error of the gap history against substeps = 640 at the same T_c, per substeps.

    The error is the largest |gap - gap_ref| over the sampled times, in D
    (D = 0.1 in both scenes); T_c = 0.04 D was the old default, 0.075 D the new cap.
    """
    rows = []
    for name in PAIR_SCENES:
        for a in tc_over_d:
            ref, _, _ = pair_gap(name, T_c=a * 0.1, substeps=640, output_interval=a * 0.05)
            for sub in substeps:
                gap, cpu, scene = pair_gap(
                    name, T_c=a * 0.1, substeps=sub, output_interval=a * 0.05
                )
                rows.append(
                    {
                        "scene": name,
                        "tc_over_d": a,
                        "substeps": sub,
                        "dt": scene.time_step,
                        "max_gap_error_over_D": float(abs(gap - ref).max()),
                        "cpu_seconds": cpu,
                    }
                )
    return rows


def format_pair_table(rows: list[dict]) -> str:
    lines = [
        "two-particle scenes: max |gap - gap(substeps=640, same T_c)| / D",
        f"{'scene':8s} {'T_c/D':>6s} {'substeps':>8s} {'dt':>9s} {'error/D':>10s} {'cpu s':>7s}",
    ]
    for r in rows:
        lines.append(
            f"{r['scene']:8s} {r['tc_over_d']:6g} {r['substeps']:8d} {r['dt']:9.1e} "
            f"{r['max_gap_error_over_D']:10.2e} {r['cpu_seconds']:7.3f}"
        )
    return "\n".join(lines)


# ----------------------------------------------------------- campaign cost
def _campaign_run(fields: dict) -> dict:
    from floclab.engine.dem.errors import SimulationError
    from floclab.engine.dem.runner import simulate
    from floclab.engine.dem.scene import Scene

    scene = Scene(**fields)
    t0 = time.process_time()
    try:
        r = simulate(scene)
        status, steps = "ok", int(r.stats["steps"])
    except SimulationError as exc:
        status, steps = f"unstable: {exc}", 0
    return {
        **{k: fields[k] for k in ("D", "phi", "St", "Co", "rho_s", "W", "seed")},
        "N": scene.n_particles,
        "T_c_over_D": scene.contact_time / scene.D,
        "dt": scene.time_step,
        "status": status,
        "particle_steps": steps * scene.n_particles,
        "cpu_seconds": time.process_time() - t0,
    }


def campaign_sample(points: int = 100, seeds: int = 1, lhs_seed: int = 0, jobs: int = 2) -> list:
    """CPU seconds of runs of the campaign's Table-1 Latin hypercube
    (engine/campaign/sweep.py, t_end = 200) at the default numerics."""
    import multiprocessing as mp

    from floclab.engine.campaign.sweep import SweepRequest, expand

    req = SweepRequest.model_validate(
        {"lhs": {"n": points, "seed": lhs_seed}, "n_seeds": seeds, "base": {"t_end": T_END}}
    )
    fields = [
        sc.model_dump(include={"D", "phi", "St", "Co", "rho_s", "W", "seed", "t_end"})
        for sc in expand(req)
    ]
    with mp.get_context("spawn").Pool(min(jobs, 2), initializer=_warm) as pool:
        return pool.map(_campaign_run, fields, chunksize=1)


def format_campaign(rows: list[dict], runs: int = 1500, cores: int = 2) -> str:
    """Cost by region (D, phi) and the projected wall time of ``runs`` runs."""
    import numpy as np

    cpu = np.array([r["cpu_seconds"] for r in rows])
    lines = [
        f"campaign sample: {len(rows)} runs of the Table-1 hypercube at the default numerics, "
        f"t_end={T_END:g}; failures: {sum(r['status'] != 'ok' for r in rows)}",
        f"{'region':28s} {'runs':>5s} {'mean cpu s':>10s} {'max':>7s} {'share of cost':>13s}",
    ]
    for lo, hi in ((0.04, 0.06), (0.06, 0.08), (0.08, 0.1001)):
        for plo, phi_hi in ((0, 0.01), (0.01, 0.03), (0.03, 0.1)):
            sel = [r["cpu_seconds"] for r in rows if lo <= r["D"] < hi and plo <= r["phi"] < phi_hi]
            if sel:
                lines.append(
                    f"D {lo:.2f}-{min(hi, 0.1):.2f}, phi {plo:.2f}-{phi_hi:.2f}   "
                    f"{len(sel):5d} {np.mean(sel):10.2f} {max(sel):7.2f} "
                    f"{sum(sel) / cpu.sum():13.1%}"
                )
    lines.append(
        f"mean {cpu.mean():.2f} cpu-s per run (median {np.median(cpu):.2f}, max {cpu.max():.2f}); "
        f"{runs} runs on {cores} cores: {runs * cpu.mean() / cores / 60:.1f} min "
        "(CPU seconds at the load of this measurement)"
    )
    return "\n".join(lines)


# --------------------------------------------------------------------- CLI
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("accuracy-runs.jsonl"))
    parser.add_argument("--from", dest="from_file", type=Path, help="no runs: table/plot from FILE")
    parser.add_argument("--png", type=Path, default=Path("accuracy.png"))
    parser.add_argument("--cases", nargs="*", default=list(CASES), choices=list(CASES))
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--t-end", type=float, default=T_END)
    parser.add_argument(
        "--grid",
        nargs="*",
        metavar="TCD:SUB",
        help="settings T_c/D:substeps or 'default' (each case's default rule; "
        "without --grid: the main grid, the defaults and the reference)",
    )
    parser.add_argument("--finer", action="store_true", help=f"also the finer check {FINER}")
    parser.add_argument("--jobs", type=int, default=2, help="processes (at most 2)")
    parser.add_argument(
        "--summary",
        nargs="*",
        default=["default", "0.075:6", "0.04:10", "0.01:20"],
        metavar="TCD:SUB",
        help="settings summarised case by case against the reference "
        "('default': each case's default rule)",
    )
    parser.add_argument("--pairs", action="store_true", help="only the two-particle study")
    parser.add_argument(
        "--floc-gaps",
        action="store_true",
        help="with --pairs: also the bonded pairs' gaps inside an ensemble's flocs against dt "
        "(the paper case, 5 seeds; about a CPU-minute)",
    )
    parser.add_argument(
        "--rule-grid",
        action="store_true",
        help="with --pairs: also the cheap-scene rule over 48 binary scenes of Table 1's St, Co "
        "and D (about a CPU-minute)",
    )
    parser.add_argument(
        "--campaign",
        type=int,
        metavar="POINTS",
        help="only the campaign cost: POINTS runs of the Table-1 hypercube at the defaults",
    )


def _setting(text: str) -> tuple[float, int] | None:
    """'TCD:SUB' -> (T_c / D, substeps); 'default' -> None (each case's default)."""
    if text == "default":
        return None
    a, sub = text.split(":")
    return float(a), int(sub)


def main(args: argparse.Namespace) -> int:
    if args.campaign:
        rows = campaign_sample(args.campaign, jobs=args.jobs)
        args.out.with_suffix(".campaign.json").write_text(json.dumps(rows))
        print(format_campaign(rows))
        return 0
    if args.pairs:
        from floclab.engine.bench import pairs

        print(pairs.format_binary_refinement(pairs.binary_refinement()))
        print()
        print(format_pair_table(pair_study()))
        if args.rule_grid:
            print()
            print(pairs.format_rule_grid(pairs.cheap_rule_grid()))
        if args.floc_gaps:
            print()
            print(pairs.format_floc_gaps(pairs.floc_gap_study()))
        return 0
    if args.from_file is not None:
        records = load(args.from_file)
    else:
        grid = [_setting(g) for g in args.grid] if args.grid else [*MAIN_GRID, None]
        tasks = make_tasks(args.cases, grid, args.seeds, args.t_end)
        if args.finer:
            # the N = 50 cases first: the dense corner's finer runs cost the most
            dense = [c for c in args.cases if "N" not in CASES[c]]
            sparse = [c for c in args.cases if c not in dense]
            tasks += make_tasks(sparse, [FINER], args.seeds, args.t_end)
            tasks += make_tasks(dense, [FINER], args.seeds, args.t_end)
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        if args.jobs <= 1:
            _warm()
        records = run_study(tasks, args.out, jobs=args.jobs)
    print(format_table(records, args.t_end))
    summary = [_setting(i) for i in args.summary]
    for setting in summary:
        print()
        print(format_setting(records, setting, args.t_end))
    print()
    print(format_trends(records, summary, args.t_end))
    plot(records, args.png, args.t_end)
    print(f"plot: {args.png}")
    return 0
