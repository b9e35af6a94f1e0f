"""Records recomputed from stored trajectories, and a lower cap applied by truncation.

docs/analysis.md "The campaign: records from the trajectories". Small scenes
(seconds): the truncated run must be, field for field, the run made with the
lower cap, and a record from the H5MD file the record of the run itself.
"""

import numpy as np
import pytest
from floclab.engine.analysis.continuation import simulate
from floclab.engine.analysis.observables import summarize
from floclab.engine.campaign.design import record_of
from floclab.engine.campaign.rerecord import record_from_trajectory, truncated
from floclab.engine.dem.scene import Scene
from floclab.engine.io.h5md import write_result

CASE = {"N": 30, "D": 0.1, "St": 0.1, "Co": 5e-4, "seed": 3, "t_end": 4.0}


@pytest.fixture(scope="module")
def runs():
    long = simulate(Scene(**CASE, settle={"t_max": 8.0, "every": 2.0}))
    short = simulate(Scene(**CASE, settle={"t_max": 6.0, "every": 2.0}))
    return long, short


def test_a_run_truncated_at_a_lower_cap_is_the_run_with_that_cap(runs):
    long, short = runs
    assert long.continuation["capped"] and long.t[-1] == 8.0  # it went past the lower cap
    cut = truncated(long, 6.0)
    assert np.array_equal(cut.t, short.t)
    for name in ("positions", "velocities", "omega", "labels", "n_f"):
        assert np.array_equal(getattr(cut, name), getattr(short, name)), name
    assert cut.scene == short.scene
    for key in ("t_max", "t_run", "continued", "settled", "capped", "n_checks", "checks"):
        assert cut.continuation[key] == short.continuation[key], key
    assert cut.continuation["particle_steps"] == short.continuation["particle_steps"]
    assert cut.stats["particle_steps"] == short.stats["particle_steps"]
    a, b = record_of(summarize(cut)), record_of(summarize(short))
    assert {k: v for k, v in a.items() if k != "wall_s"} == {
        k: v for k, v in b.items() if k != "wall_s"
    }


def test_a_cap_beyond_the_run_changes_only_the_cap(runs):
    _, short = runs
    same = truncated(short, 8.0)
    assert np.array_equal(same.n_f, short.n_f) and same.continuation["t_max"] == 8.0
    assert same.continuation["t_run"] == short.continuation["t_run"]


def test_a_run_without_a_cap_or_below_t_end_is_refused(runs):
    long, _ = runs
    with pytest.raises(ValueError, match="t_end"):
        truncated(long, 3.0)
    fixed = simulate(Scene(**CASE))
    with pytest.raises(ValueError, match="settle"):
        truncated(fixed, 6.0)


def test_the_record_from_the_file_is_the_record_of_the_run(runs, tmp_path):
    long, short = runs
    path = write_result(long, tmp_path / "run.h5md")
    rec = record_from_trajectory(path, job_id="j")
    want = record_of(summarize(long), job_id="j")
    want["wall_s"] = long.stats["wall_seconds"]
    assert rec == want
    capped = record_from_trajectory(path, job_id="j", t_cap=6.0)
    direct = record_of(summarize(short), job_id="j")
    assert {k: v for k, v in capped.items() if k != "wall_s"} == {
        k: v for k, v in direct.items() if k != "wall_s"
    }
    assert capped["wall_s"] == pytest.approx(long.stats["wall_seconds"] * 0.75, rel=0.01)
