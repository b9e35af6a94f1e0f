"""Standard scenes, determinism, validation, loud failure, progress and stopping."""

import json
import math

import numpy as np
import pytest
from floclab.engine import Scene, SimulationError, simulate
from floclab.engine.result import FORCE_COMPONENTS
from floclab.engine.runner import InitialState
from pydantic import ValidationError


def test_ensemble_initial_state_has_no_bonds_and_is_seeded():
    s = Scene(N=200, D=0.05, t_end=0.5)
    r1 = simulate(s)
    assert r1.n_f[0] == 200
    r2 = simulate(s.model_copy(update={"seed": 1}))
    assert not np.array_equal(r1.positions[0], r2.positions[0])


def test_same_scene_same_bits():
    s = Scene(N=60, D=0.1, St=0.1, Co=2e-3, t_end=5.0, seed=4)
    a, b = simulate(s), simulate(s)
    for name in ("positions", "velocities", "omega", "labels", "n_f"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.n_f[-1] < a.n_f[0]  # something happened


def test_phi_gives_n():
    s = Scene(phi=0.09, D=0.04, t_end=1)
    assert s.n_particles == round(6 * 0.09 * 4 / (math.pi * 0.04**2))
    assert s.volume_fraction == pytest.approx(0.09, rel=0.01)


@pytest.mark.parametrize(
    "bad, field",
    [
        ({"D": 0}, "D"),
        ({"D": -0.1}, "D"),
        ({"St": -1}, "St"),
        ({"D": float("nan")}, "D"),
        ({"Co": float("inf")}, "Co"),
        ({"N": 0}, "N"),
        ({"N": 5000, "D": 0.1}, "N"),
        ({"Lx": 3.0}, "Lx"),
        ({"D": 1.0}, "D"),
        ({"W": -1}, "W"),
        ({"rho_s": 0}, "rho_s"),
        ({"N": 10, "phi": 0.01}, "phi"),
        ({"bogus": 1}, "bogus"),
        ({"substeps": 2}, "substeps"),
    ],
)
def test_impossible_scenes_are_refused_naming_the_field(bad, field):
    data = {"N": 20, **bad}
    with pytest.raises(ValidationError) as err:
        Scene.model_validate(data)
    text = str(err.value)
    assert field in text


def test_scene_json_round_trip():
    s = Scene(N=20, D=0.08, St=2.0, W=0.5, seed=3)
    assert Scene.model_validate(json.loads(s.model_dump_json())) == s


def test_binary_scene_records_every_force_and_net_is_their_sum():
    r = simulate(Scene(kind="binary", Co=5e-4, t_end=2.0))
    assert set(r.forces) == set(FORCE_COMPONENTS)
    total = sum(r.forces[c] for c in FORCE_COMPONENTS if c != "net")
    assert np.allclose(r.forces["net"], total, rtol=0, atol=1e-15)
    # at t = 0 the gap is lambda/2: cohesion is at its maximum Co, pointing +x
    assert r.forces["cohesion"][0] == pytest.approx([5e-4, 0.0], abs=1e-12)
    assert r.gap[0] == pytest.approx(0.1 / 40, rel=1e-9)


def test_binary_scene_breaks_or_aggregates_with_Co():
    """The strain at (1, 1) pulls the pair apart with drag ~ (m/St) * d/2;
    cohesion Co = 1e-4 loses (breakage), Co = 2e-3 wins (aggregation, the gap
    settles below lambda/2 and stays there)."""
    weak = simulate(Scene(kind="binary", Co=1e-4, t_end=3.0))
    strong = simulate(Scene(kind="binary", Co=2e-3, t_end=3.0))
    lam = 0.1 / 20
    assert weak.gap[-1] > 2 * lam
    assert strong.gap[-1] < lam / 2
    assert np.ptp(strong.gap[-50:]) < 0.05 * lam  # settled
    assert strong.n_f[-1] == 1 and weak.n_f[-1] == 2


def test_overlap_beyond_the_bound_fails_loudly():
    # a violent collision with a very tight bound: the bound trips
    s = Scene(N=2, D=0.1, St=1e12, Co=0, lubrication=False, t_end=0.1, max_overlap=0.001)
    with pytest.raises(SimulationError) as err:
        simulate(s, initial=InitialState([[0.5, 0.5], [0.61, 0.5]], [[1.0, 0], [-1.0, 0]]))
    e = err.value
    assert e.particles == (0, 1) and e.step > 0 and 0 < e.t < 0.1
    assert "overlap" in str(e) and "particles [0, 1]" in str(e)


def test_non_finite_input_fails_loudly():
    with pytest.raises(ValueError):
        simulate(Scene(N=1, t_end=0.1), initial=InitialState([[0.5, np.nan]]))


def test_progress_is_reported_and_stop_ends_the_run_early():
    seen = []
    s = Scene(N=30, t_end=10.0, output_interval=0.5)
    r = simulate(s, progress=lambda f, t: seen.append((f, t)), should_stop=lambda: len(seen) >= 5)
    assert not r.completed
    assert len(seen) == 5 and r.n_frames <= 6
    fr = [f for f, _ in seen]
    assert fr == sorted(fr) and 0 < fr[-1] < 1
    full = simulate(s.model_copy(update={"t_end": 1.0}), progress=lambda f, t: seen.append((f, t)))
    assert full.completed and seen[-1][0] == pytest.approx(1.0)


def test_a_run_shorter_than_the_output_interval_stops_at_t_end():
    s = Scene(N=5, t_end=0.1, output_interval=0.5)
    r = simulate(s)
    assert r.t[-1] == pytest.approx(0.1, rel=1e-9)
    assert r.stats["steps"] == round(0.1 / s.time_step)
