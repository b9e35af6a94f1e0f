"""Continuation of a run until settled (engine.analysis.continuation, floclab.engine.simulate).

docs/analysis.md "Continuation". That a Run continued is bitwise the
straight run is the engine's: tests/engine/dem/test_runner.py. Small scenes
(seconds).
"""

import numpy as np
import pytest
from floclab.engine import simulate
from floclab.engine.dem.scene import Scene

CASE = {"N": 30, "D": 0.1, "St": 0.1, "Co": 5e-4, "seed": 3}


def test_an_unsettled_run_goes_on_until_settled():
    scene = Scene(**CASE, t_end=10.0, settle={"t_max": 200.0, "every": 5.0})
    r = simulate(scene)
    c = r.continuation
    assert c["continued"] and c["settled"] and not c["capped"]
    assert 10.0 < c["t_run"] < 200.0 and r.t[-1] == c["t_run"]
    assert c["checks"][0]["t"] == 10.0 and not c["checks"][0]["settled"]
    assert c["checks"][-1]["settled"] and c["checks"][-1]["t"] == c["t_run"]
    assert c["particle_steps"] == scene.n_particles * r.stats["steps"]
    assert c["particle_steps"] > c["particle_steps_at_t_end"]
    # the prefix is the run of fixed length t_end, and the whole the straight run to t_run
    fixed = simulate(Scene(**CASE, t_end=10.0))
    assert np.array_equal(r.n_f[: fixed.n_frames], fixed.n_f)
    straight = simulate(Scene(**CASE, t_end=c["t_run"]))
    assert np.array_equal(r.positions, straight.positions)
    from floclab.engine.analysis.observables import summarize

    s = summarize(r)
    assert s["settled"] and not s["capped"] and s["window"] == [c["t_run"] / 4, c["t_run"]]


def test_a_run_that_reaches_its_cap_is_flagged():
    from floclab.engine.analysis.observables import summarize
    from floclab.engine.campaign.design import record_of

    scene = Scene(**CASE, t_end=4.0, settle={"t_max": 8.0, "every": 2.0})
    r = simulate(scene)
    assert r.continuation["capped"] and not r.continuation["settled"]
    assert r.t[-1] == 8.0 and [c["t"] for c in r.continuation["checks"]] == [4.0, 6.0, 8.0]
    s = summarize(r)
    assert s["capped"] and not s["settled"]
    assert any("cap" in w for w in s["warnings"])
    rec = record_of(s)
    assert rec["capped"] is True and rec["unsettled"] is True and rec["t_run"] == 8.0


def test_a_settled_run_pays_nothing():
    # no cohesion: nothing aggregates, N_f = N throughout, settled at t_end
    scene = Scene(**CASE | {"Co": 0.0}, t_end=4.0, settle={})
    r = simulate(scene)
    c = r.continuation
    assert c["settled"] and not c["continued"] and c["t_run"] == 4.0
    assert c["particle_steps"] == c["particle_steps_at_t_end"] == scene.n_particles * scene.n_steps
    assert c["t_max"] == 12.0 and c["every"] == 0.5  # defaults: 3 t_end, t_end / 8


def test_precision_keeps_a_settled_run_going():
    scene = Scene(**CASE, t_end=4.0, settle={"t_max": 6.0, "every": 1.0, "precision": 1e-6})
    c = simulate(scene).continuation
    assert c["capped"] and c["t_run"] == 6.0 and c["precise"] is False


def test_the_cap_is_validated_and_limits_count_at_the_cap():
    from floclab.service.processes.base import LimitError
    from floclab.service.processes.simulate import check_scene
    from floclab.service.settings import Settings

    with pytest.raises(ValueError, match="t_max"):
        Scene(**CASE, t_end=10.0, settle={"t_max": 5.0})
    scene = Scene(**CASE, t_end=10.0, settle={"t_max": 1000.0})
    assert scene.max_steps == 100 * scene.n_steps
    settings = Settings(max_steps=scene.n_steps * 10)
    check_scene(Scene(**CASE, t_end=10.0), settings)
    with pytest.raises(LimitError, match="max_steps"):
        check_scene(scene, settings)


def test_the_content_key_knows_the_settle_option():
    from floclab.service.store import reuse

    plain = reuse.content_key({**CASE, "t_end": 10.0})
    settle = reuse.content_key({**CASE, "t_end": 10.0, "settle": {}})
    spelled = reuse.content_key({**CASE, "t_end": 10.0, "settle": {"t_max": 30.0, "every": 1.25}})
    assert settle == spelled != plain
    assert "settle" not in reuse.canonical_scene({**CASE, "t_end": 10.0})


def test_a_continued_run_round_trips_through_h5md(tmp_path):
    from floclab.engine.io.h5md import read_result, write_result

    r = simulate(Scene(**CASE, t_end=4.0, settle={"t_max": 6.0, "every": 2.0}))
    back = read_result(write_result(r, tmp_path / "run.h5md"))
    assert back.scene == r.scene and back.scene.settle is not None
    assert back.continuation == r.continuation
    assert np.array_equal(back.n_f, r.n_f) and back.t[-1] == r.continuation["t_run"]


def test_every_entry_runs_a_scene_through_the_continuation():
    """floclab.engine.simulate (the service's simulate process) and the CLI's run: one entry."""
    import inspect

    import floclab.engine
    from floclab.engine.analysis import continuation
    from floclab.engine.cli import run
    from floclab.service.processes import simulate

    assert floclab.engine.simulate is continuation.simulate
    assert "from floclab.engine import simulate" in inspect.getsource(simulate.execute)
    source = inspect.getsource(run)
    assert "engine.analysis.continuation import" in source
    assert "engine.dem.runner import simulate" not in source


def test_a_scene_without_settle_is_the_engine_s_fixed_run():
    from floclab.engine.dem.runner import simulate as fixed_run

    scene = Scene(**CASE, t_end=4.0)
    a, b = simulate(scene), fixed_run(scene)
    assert a.continuation is None and b.continuation is None
    for name in ("t", "positions", "velocities", "omega", "labels", "n_f"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
