"""The runner: one fixed-length run, and a Run that continues its own trajectory.

The continuation until settled that rests on it: tests/engine/analysis/test_continuation.py.
Small scenes (seconds).
"""

import numpy as np
import pytest
from floclab.engine.dem import integrate as ig
from floclab.engine.dem.runner import Run, simulate
from floclab.engine.dem.scene import Scene

CASE = {"N": 30, "D": 0.1, "St": 0.1, "Co": 5e-4, "seed": 3}


def test_a_run_continued_is_bitwise_the_straight_run():
    short, long = Scene(**CASE, t_end=4.0), Scene(**CASE, t_end=11.0)
    run = Run(short)
    assert run.advance_to(short.n_samples + 1)
    assert run.advance_to(long.n_samples + 1)
    straight = Run(long)
    straight.advance_to(long.n_samples + 1)
    a, b = run.result(), straight.result()
    assert np.array_equal(a.t, b.t)
    for name in ("positions", "velocities", "omega", "labels", "n_f"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    # the engine state itself: velocities, spin, the contact springs and the list
    assert np.array_equal(run.st.x, straight.st.x)
    assert np.array_equal(run.st.u, straight.st.u) and np.array_equal(run.st.w, straight.st.w)
    n_pairs = int(straight.st.info[ig.I_N_PAIRS])
    assert n_pairs > 0 and int(run.st.info[ig.I_N_PAIRS]) == n_pairs
    assert np.array_equal(run.st.nl.spring[:n_pairs], straight.st.nl.spring[:n_pairs])
    assert np.abs(straight.st.nl.spring[:n_pairs]).max() > 0  # contacts were loaded
    assert a.stats["steps"] == b.stats["steps"] == long.n_steps
    # and simulate() of the long scene is that same run
    assert np.array_equal(simulate(long).n_f, b.n_f)


def test_the_engine_refuses_a_scene_that_asks_to_settle():
    """Going on past t_end is the settling test's call, above the engine."""
    with pytest.raises(ValueError, match="floclab.engine.simulate"):
        simulate(Scene(**CASE, t_end=4.0, settle={}))
