"""The equilibrium estimate n_f_eq on synthetic N_f(t) series with known limits.

engine.analysis.observables "The equilibrium estimate": a settled run's window
mean, an unsettled run's last-quarter mean. Each test knows the series' limit
and checks the estimate against it, and where the rule exists to avoid a
failure (a staircase that the exponential misses) that the other estimates do
fail there.
"""

import math

import numpy as np
import pytest
from floclab.engine.analysis.observables import fit_nf, summarize, tail_mean
from floclab.engine.campaign.design import record_of

T = np.arange(0, 1201) * 0.5  # 0..600 every 0.5, as a capped campaign run


def staircase(n: int, plateau: int, t_freeze: float, seed: int = 0) -> np.ndarray:
    """N_f falling by single coalescences at random times to ``plateau`` at t_freeze,
    then frozen (the capped campaign runs' shape: docs/analysis.md)."""
    rng = np.random.default_rng(seed)
    times = np.sort(rng.uniform(0, t_freeze, n - plateau))
    times[-1] = t_freeze
    return n - np.searchsorted(times, T, side="right")


def test_a_frozen_staircase_is_estimated_by_its_plateau_where_the_exponential_misses():
    y = staircase(40, 4, 350.0)
    fit = fit_nf(T, y, 40)
    assert not fit.settled  # the exponential's asymptote sits between two steps
    assert fit.eq_rule == "tail" and fit.n_f_eq == 4.0 == fit.n_f_tail
    assert abs(fit.n_f_asymptote - 4.0) > 0.05 * 4.0  # the previous rule's error
    assert fit.n_f_min > 1.05 * 4.0  # the window mean still holds the early decay


def test_a_settled_run_keeps_its_window_mean():
    rng = np.random.default_rng(1)
    y = np.clip(np.rint(20 + 30 * np.exp(-T / 15) + rng.normal(0, 1.0, T.size)), 1, 50)
    fit = fit_nf(T, y, 50)
    assert fit.settled and fit.eq_rule == "window" and fit.n_f_eq == fit.n_f_min
    assert fit.n_f_eq == pytest.approx(20.0, abs=3 * fit.n_f_min_se)


@pytest.mark.parametrize("tau", [100.0, 200.0, 400.0])
def test_an_unsettled_smooth_decay_has_the_tail_mean_and_its_stated_bias(tau):
    """A slow exponential A e^(-t/tau) + C: the last quarter's mean is
    C + A tau (e^(-3T/4tau) - e^(-T/tau)) / (T/4) exactly (the bias the docs state for
    a run still decaying), and closer to C than the window mean."""
    A, C = 30.0, 10.0
    y = C + A * np.exp(-T / tau)
    fit = fit_nf(T, y, 50)
    assert not fit.settled and fit.eq_rule == "tail"
    Tend = T[-1]
    exact = C + A * tau * (math.exp(-0.75 * Tend / tau) - math.exp(-Tend / tau)) / (Tend / 4)
    assert fit.n_f_eq == pytest.approx(exact, rel=2e-3)  # the trapezoid of 301 frames
    assert abs(fit.n_f_eq - C) < abs(fit.n_f_min - C)


def test_tail_mean_is_the_mean_of_the_last_quarter_of_any_grid():
    t = np.linspace(10.0, 50.0, 41)  # t0 = 10: the quarter is 40..50
    y = np.where(t >= 40.0, 3.0, 9.0)
    assert tail_mean(t, y) == 3.0
    assert tail_mean(t, np.where(t >= 41.0, 3.0, 9.0)) == pytest.approx((9 + 10 * 3) / 11)


def test_the_summary_and_record_carry_the_estimate():
    from floclab.engine.analysis.continuation import simulate
    from floclab.engine.dem.scene import Scene

    result = simulate(Scene(N=30, D=0.1, St=0.1, Co=5e-4, seed=3, t_end=4.0))
    s = summarize(result)
    rec = record_of(s)
    assert s["n_f_eq"] == rec["n_f_eq"] == s["fit"]["n_f_eq"]
    assert rec["eq_rule"] == ("window" if s["settled"] else "tail")
    if not s["settled"]:
        assert rec["n_f_eq"] == tail_mean(result.t, result.n_f)
        assert "last quarter" in s["warnings"][0]
