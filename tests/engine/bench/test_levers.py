"""`floclab bench levers`: the savings and the changes it reports are those of
the runs it reads (synthetic N_f(t) with known answers, and a real H5MD file)."""

from __future__ import annotations

import numpy as np
import pytest
from floclab.engine.analysis.observables import fit_nf
from floclab.engine.bench import levers
from floclab.engine.dem.scene import TC_OVER_D, Scene, tc_ceiling


def _run(n_f, scene: Scene, dt_out: float = 0.5) -> dict:
    t = dt_out * np.arange(len(n_f))
    steps = int(round(t[-1] / scene.time_step))
    return {
        "id": "x",
        "scene": scene,
        "t": t,
        "n_f": np.asarray(n_f, dtype=np.int64),
        "dt": scene.time_step,
        "particle_steps": scene.n_particles * steps,
        "capped": False,
    }


def _decay(tau: float, t_end: float, seed: int, n: int = 50, floor: int = 10) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = 0.5 * np.arange(int(t_end / 0.5) + 1)
    mean = floor + (n - floor) * np.exp(-t / tau)
    return np.clip(np.round(mean + rng.normal(0, 1.0, t.size)), 1, n).astype(int)


def test_a_run_settled_early_stops_at_the_first_passing_check_and_saves_the_rest():
    scene = Scene(N=50, t_end=200)
    run = _run(_decay(2.0, 400.0, 0), scene)  # settled long before 50
    out = levers.early_stop(run, t_min=50, every=25)
    assert out["t_stop"] == 50.0 and out["t_run"] == 400.0
    assert out["particle_steps_stop"] == pytest.approx(run["particle_steps"] / 8, rel=1e-6)
    # the estimate there is the landed estimator's on the truncated series
    k = int(np.searchsorted(run["t"], 50.0 + 1e-9))
    assert out["stopped"]["n_f_min"] == fit_nf(run["t"][:k], run["n_f"][:k], 50).n_f_min
    assert out["full"]["n_f_min"] == fit_nf(run["t"], run["n_f"], 50).n_f_min


def test_a_slow_run_is_not_stopped_before_it_settles():
    scene = Scene(N=50, t_end=200)
    run = _run(_decay(60.0, 400.0, 1), scene)  # still decaying at 100
    out = levers.early_stop(run, t_min=50, every=25)
    assert out["t_stop"] > 100
    # a lower cap stops it there whatever it shows, with the estimate of that length
    capped = levers.early_stop(run, t_min=200, every=25, t_cap=120)
    assert capped["t_stop"] <= 120
    k = int(np.searchsorted(run["t"], 120 + 1e-9))
    assert capped["stopped"]["n_f_min"] == fit_nf(run["t"][:k], run["n_f"][:k], 50).n_f_min


def test_the_bias_table_is_the_mean_change_over_the_points_seed_se():
    scene = Scene(N=50, t_end=200)
    runs = [_run(_decay(5.0, 200.0, s), scene.model_copy(update={"seed": s})) for s in range(5)]
    same = [levers.early_stop(r, t_min=200, every=25) for r in runs]  # no stop before the end
    table = levers.bias_table(runs, same)
    assert table["n_f_min"]["points"] == 1 and table["n_f_min"]["mean_r"] == 0.0
    # shift every stopped estimate by one seed se: r = 1
    full = [o["full"]["n_f_min"] for o in same]
    se = np.std(full, ddof=1) / np.sqrt(len(full))
    shifted = [
        {**o, "stopped": {**o["stopped"], "n_f_min": o["full"]["n_f_min"] + se}} for o in same
    ]
    assert levers.bias_table(runs, shifted)["n_f_min"]["mean_r"] == pytest.approx(1.0)


@pytest.mark.parametrize(
    "fields",
    [
        dict(N=50),
        dict(D=0.04, phi=0.09),
        dict(D=0.0537, N=40, Co=0.02),
        dict(D=0.045, N=60, Co=0.025, rho_s=1.0, St=9.0),  # the overlap rule binds
        dict(N=50, St=0.01, Co=2.5e-3),  # the lubrication margin's 12 steps
    ],
)
def test_the_rules_time_step_is_the_scenes_own_at_its_own_ceiling(fields):
    """The counts of the ceiling and overlap levers rest on rule_time_step: at a
    scene's own ceiling it must give the scene's own dt."""
    scene = Scene(**fields)
    assert levers.rule_time_step(scene, tc_ceiling(scene.D)) == pytest.approx(
        scene.time_step, rel=1e-12
    )


def test_the_ceiling_and_overlap_levers_count_particle_steps_as_one_over_dt():
    dense = Scene(D=0.04, phi=0.09, t_end=10)
    dilute = Scene(D=0.04, phi=0.005, t_end=10)
    runs = [_run([430] * 21, dense), _run([5] * 21, dilute)]
    runs[1]["n_f"][:] = 5
    reg = levers.region_ceiling(runs, phi_dense=0.03)
    lifted = runs[1]["particle_steps"] * dilute.time_step / levers.rule_time_step(dilute, TC_OVER_D)
    assert reg["before"] == runs[0]["particle_steps"] + runs[1]["particle_steps"]
    assert reg["after"] == pytest.approx(runs[0]["particle_steps"] + lifted)
    assert lifted < 0.6 * runs[1]["particle_steps"]  # 0.04 D -> 0.075 D: ~1.9 times fewer
    # nothing shortened by the overlap rule here
    assert levers.overlap_share(runs)["runs"] == 0
    strong = Scene(D=0.045, N=60, Co=0.025, St=9.0, t_end=10)
    ov = levers.overlap_share([_run([60] * 21, strong)])
    assert ov["runs"] == 1 and ov["at_ceiling"] < ov["shortened"]


def test_read_run_takes_n_f_and_the_cost_from_an_h5md_file(tmp_path):
    from floclab.engine import simulate
    from floclab.engine.io.h5md import write_result

    scene = Scene(N=12, t_end=3.0, settle={"t_max": 6.0})
    result = simulate(scene)
    path = write_result(result, tmp_path / "abc.h5md")
    run = levers.read_run(path)
    assert run["id"] == "abc" and run["scene"] == scene
    np.testing.assert_array_equal(run["n_f"], result.n_f)
    np.testing.assert_array_equal(run["t"], result.t)
    assert run["particle_steps"] == result.stats["particle_steps"]
    assert run["capped"] == result.continuation["capped"]


def test_contact_free_frames_are_those_without_a_pair_in_contact(tmp_path):
    """Against a brute-force minimum-image count on a run whose pairs meet."""
    from floclab.engine.dem.runner import simulate
    from floclab.engine.dem.scene import ZETA_MIN_OVER_D
    from floclab.engine.io.h5md import write_result

    scene = Scene(N=40, D=0.1, Co=2.5e-3, t_end=20.0, output_interval=0.25)
    result = simulate(scene)
    path = write_result(result, tmp_path / "run.h5md")
    free, frames = levers.contact_free_frames(path)
    x = result.positions
    d = x[:, :, None, :] - x[:, None, :, :]
    d -= 2.0 * np.round(d / 2.0)
    r = np.sqrt((d**2).sum(-1)) + np.eye(40) * 10
    expected = int((r.min(axis=(1, 2)) >= scene.D * (1 + ZETA_MIN_OVER_D)).sum())
    assert frames == result.n_frames and free == expected
    assert 0 < free < frames  # the run starts apart and forms contacts
