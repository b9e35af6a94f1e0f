"""`floclab bench capped`: what a capped run's equilibrium estimate is, measured.

docs/analysis.md "The equilibrium of a capped run". On a campaign's own runs
(a service's data folder, ``trajectories/``, and the records CSV that lists
them):

* **a truth set** (:func:`pick`): capped runs stratified over the regions
  St < 1/4, N >= 50, phi > 0.03 and W < 1/pi (one to three runs per cell of
  the 16, distinct design points, each cell's costliest quarter left out),
  re-run with the same scene and seed far past the cap (:func:`rerun`:
  ``--t-long``; the first part is checked bitwise against the stored run),
  their truth the long run's mean over its last half;
* **the candidates** (:data:`CANDIDATES`, and the asymptote with the decay
  rate pooled over a design point's seeds, :func:`pooled`), each applied to
  every run truncated at each cap of ``--caps`` — which is what that cap
  would have produced, the continuation being bitwise the straight run;
* their error against the truth (bias, sd, rms of ln N_max, share within
  +-30 %), their seed-to-seed ceiling over the whole campaign (each run
  against its point's other seeds: engine.laws.validation.noise_ceiling),
  and the particle-steps of each cap.

    floclab bench capped --trajectories DATA/trajectories --records CSV
        [--t-long 2400] [--caps 200 300 400 600] [--out DIR] [--jobs 2] [--json OUT]

The re-runs are kept in ``--out`` (one .npz of N_f(t) per run) and not
repeated when there.
"""

from __future__ import annotations

import argparse
import json
import math
import random
from collections import defaultdict
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from floclab.engine.analysis.observables import fit_nf, tail_mean
from floclab.engine.bench.levers import point_of, read_run
from scipy import optimize

#: cells of the truth set: St < 1/4, N >= 50, phi > 0.03, W < 1/pi
CELLS: dict[str, Callable[[Any], bool]] = {
    "St<1/4": lambda s: s.St < 0.25,
    "N>=50": lambda s: s.n_particles >= 50,
    "phi>0.03": lambda s: s.volume_fraction > 0.03,
    "W<1/pi": lambda s: s.W < 1 / math.pi,
}
_EPS = 1e-9


def _after(t: np.ndarray, share: float) -> np.ndarray:
    return t >= t[0] + share * (t[-1] - t[0]) - _EPS * max(1.0, t[-1])


def _exp_tail(t: np.ndarray, y: np.ndarray, n: int, start: float) -> float:
    """Asymptote of A e^(b t) + C fitted on t >= start share of the run alone."""
    m = _after(t, start)
    tt, yy = t[m] - t[m][0], y[m].astype(float)
    c0 = float(yy[-max(1, len(yy) // 4) :].mean())
    a0 = max(float(yy[: max(1, len(yy) // 8)].mean()) - c0, 1e-3)
    b0 = -3.0 / (tt[-1] + _EPS)
    res = optimize.least_squares(
        lambda p: p[0] * np.exp(p[2] * tt) + p[1] - yy,
        [a0, c0, b0],
        bounds=([0, 1, -np.inf], [n, n, 0]),
        x_scale=[n, n, abs(b0)],
        method="trf",
    )
    return float(res.x[1])


def _power_tail(t: np.ndarray, y: np.ndarray, n: int) -> float:
    """C of C + A (t/T)^-p on the window (a coarsening tail)."""
    m = _after(t, 0.25)
    tt, yy = t[m], y[m].astype(float)
    c0 = float(yy[-max(1, len(yy) // 4) :].mean())
    res = optimize.least_squares(
        lambda p: p[0] * (tt / t[-1]) ** (-p[2]) + p[1] - yy,
        [max(float(yy[0]) - c0, 1e-3), c0, 1.0],
        bounds=([0, 1, 0.05], [n, n, 5.0]),
        method="trf",
    )
    return float(res.x[1])


def _aitken(t: np.ndarray, y: np.ndarray, n: int) -> float:
    """Aitken's delta^2 on the means of quarters 2, 3, 4 (the limit of a geometric
    approach), the correction at most one quarter-to-quarter drop; the last quarter's
    mean when the means do not fall."""
    q = [float(y[_after(t, a) & ~_after(t, a + 0.25)].mean()) for a in (0.25, 0.5)]
    q.append(float(y[_after(t, 0.75)].mean()))
    d1, d2 = q[0] - q[1], q[1] - q[2]
    if d1 <= 0 or d2 <= 0:
        return q[2]
    r = min(d2 / d1, 0.5)
    return float(min(max(q[2] - d2 * r / (1 - r), 1.0), n))


def _free(t: np.ndarray, y: np.ndarray, n: int) -> float:
    asymptote = fit_nf(t, y, n).n_f_asymptote
    if asymptote is None:
        raise ValueError("the free fit gave no asymptote")
    return float(asymptote)


#: name -> estimate of N_f's equilibrium from a run's N_f(t) (t, n_f, N)
CANDIDATES: dict[str, Callable[[np.ndarray, np.ndarray, int], float]] = {
    "window": lambda t, y, n: float(y[_after(t, 0.25)].mean()),
    # the shipped rule itself, so the bench measures what the records carry
    "last_quarter": lambda t, y, n: tail_mean(t, y),
    "last_half": lambda t, y, n: float(y[_after(t, 0.5)].mean()),
    "last_value": lambda t, y, n: float(y[-1]),
    "free": _free,
    "exp_window": lambda t, y, n: _exp_tail(t, y, n, 0.25),
    "exp_half": lambda t, y, n: _exp_tail(t, y, n, 0.5),
    "power": _power_tail,
    "aitken": _aitken,
}


def pooled(series: Sequence[tuple[np.ndarray, np.ndarray]], n: int) -> list[float]:
    """Each seed's asymptote with one decay rate for all a point's seeds (amplitude
    and asymptote per seed by linear least squares at each rate; rate by 1-D search)."""

    def ssr(log_rate: float) -> tuple[float, list[np.ndarray]]:
        total, coefs = 0.0, []
        for t, y in series:
            X = np.column_stack([np.exp(-math.exp(log_rate) * t), np.ones_like(t)])
            c = np.linalg.lstsq(X, y.astype(float), rcond=None)[0]
            total += float(np.sum((X @ c - y) ** 2))
            coefs.append(c)
        return total, coefs

    grid = np.linspace(math.log(1e-4), math.log(10.0), 40)
    i = int(np.argmin([ssr(g)[0] for g in grid]))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    best = optimize.minimize_scalar(lambda g: ssr(g)[0], bounds=(lo, hi), method="bounded")
    return [float(np.clip(c[1], 1.0, n)) for c in ssr(float(best.x))[1]]


def truncate(run: dict[str, Any], cap: float) -> tuple[np.ndarray, np.ndarray, bool]:
    """N_f(t) of the run as a cap of ``cap`` would have left it, and whether it is capped."""
    t, y = run["t"], run["n_f"]
    k = int(np.searchsorted(t, cap * (1 + _EPS) + _EPS))
    return t[:k], y[:k], bool(k < t.size or run["capped"])


def estimates(runs: Sequence[dict[str, Any]], cap: float) -> dict[str, dict[str, Any]]:
    """Per run at ``cap``: capped, and each candidate (settled runs: the window mean)."""
    by_point: dict[tuple, list[dict[str, Any]]] = defaultdict(list)
    for r in runs:
        by_point[point_of(r["scene"])].append(r)
    out: dict[str, dict[str, Any]] = {}
    for seeds in by_point.values():
        cut = [truncate(r, cap) for r in seeds]
        pool = pooled([(t, y) for t, y, _ in cut], int(seeds[0]["scene"].n_particles))
        for r, (t, y, capped), p in zip(seeds, cut, pool):
            n = int(r["scene"].n_particles)
            window = CANDIDATES["window"](t, y, n)
            values = {k: f(t, y, n) if capped else window for k, f in CANDIDATES.items()}
            values["pooled"] = p if capped else window
            ps = r["particle_steps"] * float(t[-1]) / float(r["t"][-1])
            out[r["id"]] = {"capped": capped, "particle_steps": ps, **values}
    return out


#: the candidate floclab ships (engine.analysis.observables: n_f_eq of an unsettled run)
SHIPPED = "last_quarter"


def cap_shift(runs, low: dict, ref: dict, name: str) -> dict[str, float]:
    """How far a lower cap moves each design point's mean ln N_max (candidate ``name``),
    also in standard errors of the point's seed mean at the reference cap (the
    accuracy study's standard); points without spread are left out of r."""
    by_point: dict[tuple, list[dict[str, Any]]] = defaultdict(list)
    for r in runs:
        by_point[point_of(r["scene"])].append(r)
    d, rs = [], []
    for seeds in by_point.values():
        n = seeds[0]["scene"].n_particles
        y_ref = np.log([n / ref[r["id"]][name] for r in seeds])
        y_low = np.log([n / low[r["id"]][name] for r in seeds])
        change = float(y_low.mean() - y_ref.mean())
        d.append(change)
        se = float(y_ref.std(ddof=1)) / math.sqrt(len(seeds)) if len(seeds) > 1 else 0.0
        if se > 0:
            rs.append(change / se)
    r = np.array(rs)
    return {
        "mean": float(np.mean(d)),
        "median": float(np.median(d)),
        "mean_r": float(r.mean()),
        "beyond_1": float(np.mean(np.abs(r) > 1)),
        "beyond_2": float(np.mean(np.abs(r) > 2)),
        "points": int(r.size),
    }


def _cap_task(task) -> tuple[float, dict[str, dict[str, Any]]]:
    runs, cap = task
    return cap, estimates(runs, cap)


def pick(runs: Sequence[dict[str, Any]], seed: int = 22) -> list[str]:
    """The truth set (module docstring): ids of capped runs, stratified."""
    cells: dict[tuple, list[dict[str, Any]]] = defaultdict(list)
    for r in runs:
        if r["capped"]:
            cells[tuple(f(r["scene"]) for f in CELLS.values())].append(r)
    rng = random.Random(seed)
    chosen: list[str] = []
    points: set[tuple] = set()
    for key in sorted(cells):
        members = sorted(cells[key], key=lambda r: r["id"])
        rng.shuffle(members)
        want = 3 if len(members) >= 100 else 2 if len(members) >= 10 else 1
        rates = sorted(r["particle_steps"] / float(r["t"][-1]) for r in members)
        limit = rates[max(0, int(0.75 * len(members)) - 1)]
        for r in members:
            p = point_of(r["scene"])
            if want and r["particle_steps"] / float(r["t"][-1]) <= limit and p not in points:
                chosen.append(r["id"])
                points.add(p)
                want -= 1
    return chosen


def rerun(path: Path, t_long: float) -> dict[str, Any]:
    """The stored run's scene and seed re-run to ``t_long``; its stored part checked bitwise."""
    import h5py
    from floclab.engine.dem.runner import Run
    from floclab.engine.dem.scene import Scene

    with h5py.File(path, "r") as f:
        text = f["parameters"].attrs["scene_json"]
        scene = Scene.model_validate_json(text.decode() if isinstance(text, bytes) else text)
        stored = f["observables/n_f/value"][()]
        last = f["particles/trajectory/position/value"][-1, :, :2]
    if scene.settle is None:
        raise ValueError(f"{path}: a run of fixed length has no cap to go past")
    settle = scene.settle.model_copy(update={"t_max": float(t_long)})
    longer = scene.model_copy(update={"settle": settle})
    run = Run(longer)
    run.advance_to(stored.size)
    same = bool(np.array_equal(run.n_f(), stored)) and bool(
        np.array_equal(run.result().positions[-1], last)
    )
    run.advance_to(longer.max_samples + 1)
    return {"t": run.t_grid(), "n_f": run.n_f().copy(), "bitwise": same, "ps": run.n * run.steps}


def _rerun_task(task) -> str:
    path, t_long, dest = task
    if not dest.exists():
        out = rerun(path, t_long)
        np.savez(dest, **out)
    return str(dest)


def truth(t: np.ndarray, y: np.ndarray) -> dict[str, float]:
    """The long run's mean over its last half and its remaining drift (quarter 3 - 4)."""
    half = _after(t, 0.5)
    q3, q4 = y[half & ~_after(t, 0.75)].mean(), y[_after(t, 0.75)].mean()
    value = float(y[half].mean())
    return {"value": value, "drift": float((q3 - q4) / value)}


# --------------------------------------------------------------------- CLI
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--trajectories", type=Path, required=True, help="folder of .h5md runs")
    parser.add_argument("--records", type=Path, required=True, help="the campaign's records CSV")
    parser.add_argument("--t-long", type=float, default=2400.0, help="re-run the truth set to t")
    parser.add_argument("--caps", type=float, nargs="*", default=[200.0, 300.0, 400.0, 600.0])
    parser.add_argument("--seed", type=int, default=22, help="of the truth set's draw")
    parser.add_argument("--out", type=Path, default=Path("capped-truth"), help="re-runs kept here")
    parser.add_argument("--jobs", type=int, default=2, help="processes (at most 2)")
    parser.add_argument("--json", type=Path, help="write every figure here")


def _pool(jobs: int):
    import multiprocessing

    return multiprocessing.get_context("fork").Pool(max(1, min(jobs, 2)))


def main(args: argparse.Namespace) -> int:
    from floclab.engine.campaign.design import read_records_csv
    from floclab.engine.laws.equilibrium import run_estimates
    from floclab.engine.laws.validation import REGIONS, noise_ceiling

    rows, _ = read_records_csv(args.records)
    rec = {str(r["job_id"]): r for r in rows}
    runs = [read_run(args.trajectories / f"{i}.h5md") for i in rec]
    ids = pick(runs, args.seed)
    args.out.mkdir(parents=True, exist_ok=True)
    tasks = [(args.trajectories / f"{i}.h5md", args.t_long, args.out / f"{i}.npz") for i in ids]
    with _pool(args.jobs) as pool:
        pool.map(_rerun_task, tasks, chunksize=1)
        per_cap = dict(pool.map(_cap_task, [(runs, c) for c in args.caps]))
    long = {i: np.load(args.out / f"{i}.npz") for i in ids}
    truths = {i: truth(z["t"], z["n_f"].astype(float)) for i, z in long.items()}
    names = [*CANDIDATES, "pooled"]
    out: dict[str, Any] = {"truth_set": ids, "t_long": args.t_long, "caps": {}}
    bitwise = sum(bool(z["bitwise"]) for z in long.values())
    drifts = [v["drift"] for v in truths.values()]
    print(
        f"truth set: {len(ids)} capped runs re-run to t = {args.t_long:g} "
        f"({sum(int(z['ps']) for z in long.values()) / 1e9:.1f} G particle-steps); stored part "
        f"bitwise {bitwise}/{len(ids)}; truth = mean over the last half, its drift "
        f"median {np.median(drifts):+.3f}, max {max(drifts):+.3f}"
    )
    print("e = ln N_max(estimate) - ln N_max(truth): bias sd rms within+-30% | ceiling")
    at_end = sum(r["particle_steps"] * min(200.0, r["t"][-1]) / r["t"][-1] for r in runs)
    for cap in args.caps:
        est = per_cap[cap]
        ps = sum(v["particle_steps"] for v in est.values())
        n_capped = sum(v["capped"] for v in est.values())
        print(
            f"cap {cap:g}: {ps / 1e9:.2f} G particle-steps (x{ps / at_end:.2f} of t_end alone), "
            f"{n_capped} of {len(est)} capped"
        )
        row: dict[str, Any] = {"particle_steps": ps, "capped": n_capped, "candidates": {}}
        for name in names:
            e = np.array([math.log(truths[i]["value"] / est[i][name]) for i in ids])
            records = [{**rec[i], "n_f_min": est[i]["window"], "n_f_eq": est[i][name]} for i in rec]
            ceiling = noise_ceiling(run_estimates(records))
            shares = {k: ceiling[k]["share_within_30pct"] for k in REGIONS}
            fig: dict[str, Any] = {
                "bias": float(e.mean()),
                "median": float(np.median(e)),
                "sd": float(e.std(ddof=1)),
                "rms": float(np.sqrt(np.mean(e**2))),
                "within_30pct": float(np.mean(np.abs(np.exp(e) - 1) <= 0.3)),
                "ceiling": shares,
            }
            row["candidates"][name] = fig
            print(
                f"  {name:>13s} {fig['bias']:+.3f} {fig['sd']:.3f} {fig['rms']:.3f} "
                f"{fig['within_30pct']:4.0%} | " + " ".join(f"{v:.0%}" for v in shares.values())
            )
        out["caps"][str(cap)] = row
    print("ceiling regions: " + ", ".join(REGIONS))
    ref = max(args.caps)
    for cap in args.caps:
        if cap != ref:
            shift = cap_shift(runs, per_cap[cap], per_cap[ref], SHIPPED)
            out["caps"][str(cap)]["shift"] = shift
            print(
                f"cap {cap:g} against {ref:g} ({SHIPPED}): a point's mean ln N_max moves by "
                f"{shift['mean']:+.3f} (median {shift['median']:+.3f}); in seed se: mean "
                f"{shift['mean_r']:+.2f}, beyond 1 se {shift['beyond_1']:.0%}, beyond 2 se "
                f"{shift['beyond_2']:.0%} ({shift['points']} points)"
            )
    if args.json is not None:
        args.json.write_text(json.dumps(out, indent=1, default=float))
    return 0
