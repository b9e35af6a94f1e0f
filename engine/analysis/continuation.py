"""A scene's run with its settling: :func:`simulate` (``floclab.engine.simulate``).

:func:`simulate` is the one entry that runs a scene as the scene asks: a
scene without ``settle`` is one fixed-length run of
:func:`floclab.engine.dem.runner.simulate`; a scene with ``settle`` is
continued until its N_f(t) has settled (:func:`run_until_settled`). The
engine (``dem``) runs and continues a trajectory but does not judge it; the
judging (the settling test) is the analysis', so the driver that asks it is
here, one room above the engine, which it reaches only downwards.

docs/analysis.md "Continuation". A run with ``settle`` goes to its t_end,
then its N_f(t) is tested by the settling test of
:mod:`floclab.engine.analysis.observables` (on its last three quarters); while
it is unsettled (or, with ``precision``, not precise enough) the SAME run — its
engine state, positions, velocities and contact springs, not a fresh start —
is advanced by ``every`` and tested again, up to the cap t_max. Only runs that
have not settled by t_end pay for more steps. The Result's ``continuation``
records the checks, where and why the run stopped (settled, or capped).
"""

from __future__ import annotations

from typing import Any

from floclab.engine.analysis.observables import fit_nf
from floclab.engine.dem.result import Result
from floclab.engine.dem.runner import InitialState, ProgressFn, Run, StopFn
from floclab.engine.dem.runner import simulate as fixed_run
from floclab.engine.dem.scene import Scene

#: checks kept in the continuation record (the first and the last ones)
MAX_CHECKS_RECORDED = 40


def simulate(
    scene: Scene,
    *,
    progress: ProgressFn | None = None,
    should_stop: StopFn | None = None,
    initial: InitialState | None = None,
) -> Result:
    """Run a scene, with its settling if it asks for it, and return its sampled trajectory.

    The arguments, the errors and the determinism are those of
    :func:`floclab.engine.dem.runner.simulate`, which this is for a scene
    without ``settle``. A scene with ``settle`` runs to t_end and then goes
    on until its N_f(t) has settled, up to settle.t_max
    (:func:`run_until_settled`); ``result.continuation`` says how far and why
    it stopped.
    """
    if not isinstance(scene, Scene):
        scene = Scene.model_validate(scene)
    if scene.settle is None:
        return fixed_run(scene, progress=progress, should_stop=should_stop, initial=initial)
    run = Run(scene, initial=initial, progress=progress, should_stop=should_stop)
    return run_until_settled(run)


def run_until_settled(run: Run) -> Result:
    """Advance ``run`` to t_end, then on until settled or at its cap (module docstring)."""
    scene = run.scene
    settle = scene.settle
    if settle is None:
        raise ValueError("run_until_settled needs a scene with settle")
    frames_end = scene.n_samples + 1
    frames_cap = scene.max_samples + 1
    per_check = max(1, scene.frames_until(scene.settle_every) - 1)
    precision = settle.precision
    checks: list[dict[str, Any]] = []
    target = frames_end
    state = {"settled": False, "precise": None, "capped": False}
    while True:
        if not run.advance_to(target):
            break  # stopped from outside: the Result says completed = False
        t, n_f = run.t_grid(), run.n_f()
        if t.size >= 3:
            fit = fit_nf(t, n_f, run.n, precision=precision)
            done = fit.settled and (precision is None or bool(fit.precise))
            checks.append(
                {
                    "t": float(t[-1]),
                    "n_f_min": fit.n_f_min,
                    "n_f_asymptote": fit.n_f_asymptote,
                    "trend": fit.trend,
                    "tolerance": fit.tolerance,
                    "se": fit.n_f_min_se,
                    "settled": fit.settled,
                    "precise": fit.precise,
                }
            )
            state.update(settled=fit.settled, precise=fit.precise)
        else:
            done = False
        if done:
            break
        if target >= frames_cap:
            state["capped"] = True
            break
        target = min(target + per_check, frames_cap)
    if len(checks) > MAX_CHECKS_RECORDED:
        half = MAX_CHECKS_RECORDED // 2
        checks = checks[:half] + checks[-half:]
    t_run = run.frame_time(run.frames - 1)
    record = {
        "t_end": float(scene.t_end),
        "t_max": float(scene.t_max),
        "every": float(scene.settle_every),
        "precision": precision,
        "t_run": float(t_run),
        "continued": bool(run.frames > frames_end),
        "settled": bool(state["settled"]),
        "precise": state["precise"],
        "capped": bool(state["capped"]),
        "n_checks": len(checks),
        "checks": checks,
        "particle_steps": int(run.n * run.steps),
        "particle_steps_at_t_end": int(run.n * scene.n_steps),
    }
    return run.result(continuation=record)
