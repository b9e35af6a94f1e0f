"""Numerical studies of the engine (run from `floclab study ...`).

contact_time_study: the SPEC asks for the default contact duration T_c to be
chosen from the convergence of the observables. T_c is a model parameter
(the collision is resolved with dt = T_c / 20 in every case), so the study
varies T_c / D over a factor 8 on the paper's case (N = 50, D = 0.1,
St = 0.1, Co = 5e-4) and reports N_f,min and b (means and standard errors
over seeds) for each value.
"""

from __future__ import annotations

import statistics

from .analysis import fit_nf
from .runner import simulate
from .scene import Scene

PAPER_CASE = dict(N=50, D=0.1, St=0.1, Co=5e-4)


def contact_time_study(seeds: int = 5, t_end: float = 100.0,
                       tc_over_d: tuple[float, ...] = (0.16, 0.08, 0.04, 0.02),
                       case: dict | None = None) -> dict:
    case = dict(PAPER_CASE if case is None else case)
    rows = []
    for ratio in tc_over_d:
        nmin, b, walls = [], [], []
        for seed in range(seeds):
            scene = Scene(**case, t_end=t_end, seed=seed, T_c=ratio * case["D"])
            r = simulate(scene)
            fit = fit_nf(r.t, r.n_f, scene.n_particles)
            nmin.append(fit.n_f_min)
            b.append(fit.b)
            walls.append(r.stats["wall_seconds"])
        rows.append({
            "T_c_over_D": ratio, "T_c": ratio * case["D"],
            "n_f_min_mean": statistics.fmean(nmin),
            "n_f_min_sem": statistics.stdev(nmin) / len(nmin) ** 0.5 if len(nmin) > 1 else None,
            "b_mean": statistics.fmean(b),
            "b_sem": statistics.stdev(b) / len(b) ** 0.5 if len(b) > 1 else None,
            "wall_seconds_per_run": statistics.fmean(walls),
        })
    return {"case": case, "t_end": t_end, "seeds": seeds, "rows": rows}


def format_contact_time_study(res: dict) -> str:
    lines = [f"T_c study on {res['case']}, t_end={res['t_end']}, {res['seeds']} seeds "
             "(mean +- standard error)",
             f"{'T_c/D':>7s} {'T_c':>8s} {'N_f,min':>16s} {'b':>20s} {'s/run':>7s}"]
    for r in res["rows"]:
        ns = f" +- {r['n_f_min_sem']:.2f}" if r["n_f_min_sem"] is not None else ""
        bs = f" +- {r['b_sem']:.4f}" if r["b_sem"] is not None else ""
        lines.append(f"{r['T_c_over_D']:7.3f} {r['T_c']:8.4f} {r['n_f_min_mean']:8.2f}{ns:8s} "
                     f"{r['b_mean']:10.4f}{bs:10s} {r['wall_seconds_per_run']:7.2f}")
    return "\n".join(lines)
