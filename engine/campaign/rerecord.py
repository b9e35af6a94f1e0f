"""A campaign's records recomputed from its runs' stored trajectories.

docs/analysis.md "The campaign: records from the trajectories". A run's
record (engine.campaign.design.record_of) is derived from its summary
(engine.analysis.observables.summarize), which the service computes from the
run's Result when the run ends and which depends on nothing but the Result.
An H5MD file (engine.io.h5md) holds that Result (every output frame, the
scene, the stats and the continuation record), so summarizing the file again
gives the record the service would give with the current estimator, without
running anything: this is how a change of the estimator reaches the shipped
records.

A lower cap (``t_cap``): the continuation is bitwise the straight run and the
settling checks fall at the same times whatever the cap (t_end + k every), so
a run that stopped at t_run <= t_cap is what a run capped at t_cap gives, and
one that went past t_cap was unsettled at every check up to it: truncated at
t_cap it is what the lower cap would have produced, flagged ``capped``. Its
particle-steps are exact (N x the steps to the last frame kept); its wall
time is the stored one scaled by the share of steps kept (an estimate, said
in the continuation record).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
from floclab.engine.analysis.observables import summarize
from floclab.engine.campaign.design import record_of
from floclab.engine.dem.result import Result

#: tolerance on frame times when truncating (they are k * steps_per_sample * dt)
_EPS = 1e-9


def truncated(result: Result, t_cap: float) -> Result:
    """The Result a run capped at ``t_cap`` would have produced (module docstring).

    A run that already stopped at or before t_cap is returned as it is. A run
    of fixed length (no continuation record) cannot be truncated: ValueError,
    as for a t_cap below the scene's t_end.
    """
    cont, scene = result.continuation, result.scene
    if cont is None or scene.settle is None:
        raise ValueError("truncated: only a run continued until settled (scene.settle) has a cap")
    if not t_cap >= scene.t_end * (1 - _EPS):
        raise ValueError(f"t_cap={t_cap} is below the scene's t_end={scene.t_end}")
    t = np.asarray(result.t, dtype=float)
    k = int(np.searchsorted(t, t_cap * (1 + _EPS) + _EPS))
    settle = scene.settle.model_copy(update={"t_max": float(t_cap)})  # narrowed above
    new_scene = scene.model_copy(update={"settle": settle})
    cont = dict(cont)
    cont["t_max"] = float(t_cap)
    if k >= t.size:  # it stopped before the cap: the same run
        return dataclasses.replace(result, scene=new_scene, continuation=cont)
    steps = (k - 1) * scene.steps_per_sample
    n = int(result.n_particles)
    kept = steps / max(int(result.stats.get("steps", steps)), 1)
    stats = dict(result.stats)
    stats["steps"] = steps
    stats["particle_steps"] = n * steps
    if stats.get("wall_seconds") is not None:
        stats["wall_seconds"] = float(stats["wall_seconds"]) * kept
    checks = [c for c in cont.get("checks", []) if c["t"] <= t_cap * (1 + _EPS) + _EPS]
    cont.update(
        t_run=float(t[k - 1]),
        continued=bool(k > scene.n_samples + 1),
        settled=False,
        capped=True,
        precise=checks[-1].get("precise") if checks else None,
        checks=checks,
        n_checks=len(checks),
        particle_steps=n * steps,
        truncated_from=float(t[-1]),
        wall_note="wall time scaled by the share of steps kept (truncated run)",
    )
    return dataclasses.replace(
        result,
        scene=new_scene,
        t=result.t[:k],
        positions=result.positions[:k],
        velocities=result.velocities[:k],
        omega=result.omega[:k],
        labels=result.labels[:k],
        n_f=result.n_f[:k],
        forces=None if result.forces is None else {c: v[:k] for c, v in result.forces.items()},
        gap=None if result.gap is None else result.gap[:k],
        stats=stats,
        continuation=cont,
    )


def record_from_trajectory(
    path: str | Path, *, job_id: str | None = None, t_cap: float | None = None
) -> dict[str, Any]:
    """The record of the run stored in ``path`` (optionally capped at ``t_cap``).

    The service's path: summarize the Result, then record_of, with the run's
    wall time from its stats (as the sweep records take it). KeyError/ValueError
    as summarize and record_of raise them (a run too short to fit).
    """
    from floclab.engine.io.h5md import read_result

    result = read_result(path)
    if t_cap is not None:
        result = truncated(result, t_cap)
    rec = record_of(summarize(result), job_id=job_id)
    wall = result.stats.get("wall_seconds")
    rec["wall_s"] = None if wall is None or not math.isfinite(float(wall)) else float(wall)
    if rec.get("particle_steps") is None and result.stats.get("particle_steps") is not None:
        rec["particle_steps"] = int(result.stats["particle_steps"])
    return rec
