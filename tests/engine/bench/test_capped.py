"""`floclab bench capped`: its candidates, truncation, pooled rate and truth set on
synthetic N_f(t) with known answers (the re-run itself is engine.dem.runner.Run,
tested bitwise in tests/engine/dem and tests/engine/analysis/test_continuation.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from floclab.engine.bench import capped
from floclab.engine.dem.scene import Scene

T = 0.5 * np.arange(1201)  # 0..600


def _run(n_f, scene: Scene, *, capped_: bool, rid: str = "x") -> dict:
    t = T[: len(n_f)]
    return {
        "id": rid,
        "scene": scene,
        "t": t,
        "n_f": np.asarray(n_f, dtype=np.int64),
        "particle_steps": scene.n_particles * 1000 * len(n_f),
        "capped": capped_,
    }


def test_each_candidate_on_a_series_whose_answer_is_known():
    y = np.where(T < 300, 12, 4).astype(float)  # a step at 300: frozen from there
    est = {k: f(T, y, 40) for k, f in capped.CANDIDATES.items()}
    assert est["last_quarter"] == est["last_half"] == est["last_value"] == 4.0
    assert est["window"] == pytest.approx((150 * 12 + 300 * 4 + 4) / 451, rel=1e-3)
    assert est["aitken"] == 4.0  # quarters 3 and 4 equal: nothing to extrapolate
    # a geometric approach: Aitken recovers the limit the last quarter misses
    g = 5.0 + 20.0 * np.exp(-T / 100.0)
    assert abs(capped.CANDIDATES["aitken"](T, g, 40) - 5.0) < abs(
        capped.CANDIDATES["last_quarter"](T, g, 40) - 5.0
    )


def test_the_pooled_rate_recovers_each_seeds_asymptote():
    series = [(T, 8.0 + 30.0 * np.exp(-T / 40.0)), (T[:801], 3.0 + 30.0 * np.exp(-T[:801] / 40.0))]
    assert capped.pooled(series, 50) == pytest.approx([8.0, 3.0], abs=1e-3)


def test_a_cap_truncates_and_flags_as_the_lower_cap_would():
    scene = Scene(N=20, t_end=200, settle={"t_max": 600})
    run = _run(np.full(T.size, 5), scene, capped_=False)
    t, y, is_capped = capped.truncate(run, 400.0)
    assert t[-1] == 400.0 and y.size == 801 and is_capped
    t, y, is_capped = capped.truncate(run, 600.0)
    assert t[-1] == 600.0 and not is_capped  # it settled at 600 by itself
    est = capped.estimates([run], 400.0)["x"]
    assert est["capped"] and est["last_quarter"] == 5.0
    assert est["particle_steps"] == pytest.approx(run["particle_steps"] * 400 / 600)


def test_the_truth_set_is_stratified_capped_and_one_run_per_point():
    runs = []
    for i, (St, N, W) in enumerate(
        [(0.1, 60, 0.1), (0.1, 60, 0.1), (1.0, 20, 1.0), (1.0, 20, 2.0)]
    ):
        scene = Scene(N=N, St=St, W=W, seed=i, t_end=200, settle={"t_max": 600})
        runs.append(_run(np.full(T.size, 3), scene, capped_=True, rid=f"r{i}"))
    runs.append(_run(np.full(401, 3), Scene(N=30, t_end=200), capped_=False, rid="settled"))
    ids = capped.pick(runs)
    assert "settled" not in ids
    # r0 and r1 share a point except the seed (one of them), r2 and r3 one cell (St >= 1/4,
    # N < 50, W >= 1/pi) of fewer than 10 runs: one of them
    assert len(ids) == 2 and len({"r0", "r1"} & set(ids)) == 1
    assert len({"r2", "r3"} & set(ids)) == 1


def test_the_truth_is_the_last_half_and_its_drift_the_third_minus_the_fourth_quarter():
    t = 0.5 * np.arange(4801)
    y = np.where(t < 1800, 10.0, 8.0)
    got = capped.truth(t, y)
    assert got["value"] == pytest.approx((1200 * 10 + 1201 * 8) / 2401, rel=1e-3)
    assert got["drift"] == pytest.approx(2.0 / got["value"], rel=1e-2)
    assert math.isfinite(got["value"])


def test_the_shift_of_a_lower_cap_is_counted_in_seed_standard_errors():
    runs = []
    for s in range(4):
        scene = Scene(N=20, St=0.1, seed=s, t_end=200, settle={"t_max": 600})
        runs.append(_run(np.full(T.size, 4), scene, capped_=True, rid=f"s{s}"))
    ref = {f"s{s}": {"last_quarter": v} for s, v in enumerate([4.0, 5.0, 4.0, 5.0])}
    low = {f"s{s}": {"last_quarter": v * 1.1} for s, v in enumerate([4.0, 5.0, 4.0, 5.0])}
    got = capped.cap_shift(runs, low, ref, "last_quarter")
    y = np.log(20 / np.array([4.0, 5.0, 4.0, 5.0]))
    se = y.std(ddof=1) / 2
    assert got["mean"] == pytest.approx(-math.log(1.1))
    assert got["mean_r"] == pytest.approx(-math.log(1.1) / se)
    assert got["points"] == 1 and got["beyond_1"] == float(abs(math.log(1.1) / se) > 1)
