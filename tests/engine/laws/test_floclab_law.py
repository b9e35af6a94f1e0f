"""floclab's law: its parts against known answers, and the shipped law against issue 22's targets.

The parts: the asymptote correction of a window mean (an exact exponential),
the censored (Tobit) fit on synthetic runs through a box (known exponents),
the numpy Gaussian process against scikit-learn's, the extrapolation rule,
the uncertainty fields of a prediction. The shipped law: cross-validated by
design point on the shipped records with its hyperparameters held (seconds),
the paper case held out, the one-at-a-time exponents. Targets the shipped
records do not reach are strict xfails naming the figure (docs/analysis.md
"floclab's law: where it fails"): they turn into failures the day they pass.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from floclab.engine import laws
from floclab.engine.campaign.design import read_records_csv
from floclab.engine.io import shipped
from floclab.engine.laws import equilibrium, surrogate, sweeps, validation
from floclab.engine.laws.floclab_form import (
    fit_floclab_law,
    form_columns,
    hyperparameters,
    tobit_fit,
)


@pytest.fixture(scope="module")
def records():
    return read_records_csv(shipped.data_path(shipped.RECORDS))[0]


@pytest.fixture(scope="module")
def oat():
    return read_records_csv(shipped.data_path(shipped.OAT_RECORDS))[0]


@pytest.fixture(scope="module")
def law():
    from floclab.engine.laws.prediction import shipped_floclab_law

    return shipped_floclab_law()


@pytest.fixture(scope="module")
def cv(records, oat, law):
    return validation.cross_validate(records, oat, hyper=hyperparameters(law))


# ------------------------------------------------------------------ the parts
def test_fit_asymptote_recovers_an_exponential_curves_limit():
    """N_f = (N - N_inf) e^(b t) + N_inf: its window mean over (50, 200), corrected, is N_inf."""
    N, n_inf = 120.0, 7.5
    for b in (-0.005, -0.02, -0.08):
        t = np.linspace(50, 200, 300001)
        curve = (N - n_inf) * np.exp(b * t) + n_inf
        mean = float(np.trapezoid(curve, t) / 150.0)
        assert mean > n_inf * 1.01  # the window mean is biased high
        got = float(equilibrium.fit_asymptote(mean, N, b))
        assert got == pytest.approx(n_inf, rel=1e-6)
    # a settled (b = 0) run keeps its mean; the correction never leaves [1, N]
    assert float(equilibrium.fit_asymptote(3.0, 50, 0.0)) == 3.0
    assert float(equilibrium.fit_asymptote(1.2, 50, -0.001)) >= 1.0


def test_degenerate_b_and_censored_runs_follow_their_rules():
    base = {"St": 0.1, "Co": 1e-3, "D": 0.1, "phi": 0.05, "rho_s": 1.0, "W": 0.0, "N": 40}
    recs = [
        {**base, "n_f_min": 5.0, "b": -17.9},  # a single bond in the first interval
        {**base, "n_f_min": 1.0, "b": -0.05},  # one floc: N_max >= N
        {**base, "n_f_min": 40.0, "b": 0.0},  # no aggregation: N_max <= 1
        {**base, "n_f_min": 6.0, "b": -0.05},
    ]
    runs = equilibrium.run_estimates(recs)
    assert list(runs.censor) == [0, 1, -1, 0]
    assert list(runs.b_ok) == [False, True, False, True]
    assert "single bond" in runs.b_reason[0]
    flagged = equilibrium.run_estimates([{**recs[0], "b_degenerate": False}])
    assert flagged.b_ok[0]  # the record's own rule wins over the fallback
    # the settling estimator's records: a settled run keeps its window mean, an unsettled
    # (e.g. capped) one takes its free fit's asymptote; b_censored leaves b out
    new = [
        {**recs[3], "n_f_asymptote": 5.5, "unsettled": False, "b_censored": False},
        {**recs[3], "n_f_asymptote": 5.5, "unsettled": True, "capped": True, "b_censored": True},
    ]
    runs = equilibrium.run_estimates(new)
    assert list(runs.n_f_eq) == [6.0, 5.5] and list(runs.source) == ["window", "asymptote-field"]
    assert list(runs.b_ok) == [True, False] and list(runs.capped) == [False, True]
    # estimator 3's records say their own estimate (a capped run: its last quarter's
    # mean), which wins over the asymptote; the box's bounds are judged on it
    own = [
        {**new[1], "n_f_eq": 4.0, "eq_rule": "tail"},
        {**new[1], "n_f_eq": 1.0, "eq_rule": "tail"},  # ended in one floc
        {**new[0], "n_f_eq": 6.0, "eq_rule": "window"},
    ]
    runs = equilibrium.run_estimates(own)
    assert list(runs.n_f_eq) == [4.0, 1.0, 6.0] and list(runs.source) == ["record"] * 3
    assert list(runs.censor) == [0, 1, 0]
    assert list(equilibrium.run_estimates(own, correct=False).n_f_eq) == [6.0, 6.0, 6.0]


def test_tobit_fit_recovers_exponents_through_the_box_bounds():
    """Synthetic runs whose latent ln N_max is known, seen through [0, ln N]: the censored
    fit recovers the coefficients; least squares on the clipped values does not."""
    rng = np.random.default_rng(3)
    n = 3000
    logs = {
        "St": rng.uniform(math.log(0.01), math.log(9), n),
        "Co": rng.uniform(math.log(1.5e-4), math.log(0.025), n),
        "D": rng.uniform(math.log(0.04), math.log(0.1), n),
        "phi": rng.uniform(math.log(0.0042), math.log(0.09), n),
        "rho_s": rng.uniform(0, math.log(3), n),
        "W1": np.log1p(rng.uniform(0, 2, n)),
    }
    X = form_columns(logs)
    truth = np.array([6.0, 0.6, 0.5, -2.0, 0.4, -0.5, -0.4, -0.9, -1.5])
    latent = X @ truth + 0.3 * rng.standard_normal(n)
    log_N = np.log(rng.integers(5, 300, n).astype(float))
    y = np.clip(latent, 0.0, log_N)
    censor = np.where(latent >= log_N, 1, np.where(latent <= 0, -1, 0))
    assert (censor != 0).mean() > 0.15  # a real share sits at a bound
    beta, sigma = tobit_fit(X, y, censor, log_N)
    assert np.max(np.abs(beta - truth)) < 0.12
    assert sigma == pytest.approx(0.3, rel=0.1)
    ols = np.linalg.lstsq(X, y, rcond=None)[0]
    assert np.max(np.abs(ols - truth)) > 3 * np.max(np.abs(beta - truth))


@pytest.mark.parametrize("kind, known", [("rbf", False), ("matern32", False), ("matern32", True)])
def test_numpy_gaussian_process_matches_scikit_learn(kind, known):
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, Matern, WhiteKernel
    from sklearn.gaussian_process.kernels import ConstantKernel as Const

    rng = np.random.default_rng(0)
    F = rng.uniform(-2, 2, (60, 3))
    y = np.sin(F[:, 0]) + 0.3 * F[:, 1] ** 2 + 0.05 * rng.standard_normal(60)
    point_var = rng.uniform(0.001, 0.01, 60) if known else None
    gp = surrogate.fit_gp(F, y, kernel=kind, point_var=point_var)
    assert gp.kernel == kind
    Z = (F - F.mean(0)) / F.std(0)
    shape = (
        RBF(gp.length_scales, "fixed")
        if kind == "rbf"
        else Matern(gp.length_scales, "fixed", nu=1.5)
    )
    kernel = Const(gp.amplitude, "fixed") * shape + WhiteKernel(gp.noise, "fixed")
    alpha = 1e-10 if point_var is None else np.asarray(gp.point_noise) + 1e-10
    if known:  # the known variances are the targets' (y units), stored in f units
        np.testing.assert_allclose(np.asarray(gp.point_noise) * gp.y_std**2, point_var)
    ref = GaussianProcessRegressor(kernel, alpha=alpha, normalize_y=True, optimizer=None).fit(Z, y)
    Q = rng.uniform(-2.5, 2.5, (25, 3))
    mean, var = gp.predict(Q)
    ref_mean, ref_sd = ref.predict((Q - F.mean(0)) / F.std(0), return_std=True)
    np.testing.assert_allclose(mean, ref_mean, rtol=1e-6, atol=1e-8)
    # scikit-learn's sd includes the white noise; ours is of the latent mean
    np.testing.assert_allclose(np.sqrt(var + gp.noise * gp.y_std**2), ref_sd, rtol=1e-5, atol=1e-8)


# ------------------------------------------------------------ the shipped law
def _predict(**dimensionless):
    return laws.predict(
        {"dimensionless": dimensionless, "law": "floclab", "calibration": "none", "n_t": 3}
    )


def test_the_extrapolation_rule_is_the_closed_forms_exponents_from_the_edge(law):
    """Outside the range the prediction moves from the edge's value with the closed
    form's exponents of the edge's regime (docs/analysis.md), and says so."""
    case = {"Co": 5e-4, "D": 0.1, "phi": 0.0654, "rho_s": 1.0, "W": 0.0}
    lo = law.surrogate.range["St"][0]
    hi = law.surrogate.range["St"][1]
    e_low = law.n_max.exponents["St"]
    e_high = e_low + law.n_max.hinges["St"]["slope"]
    edge = _predict(St=lo, **case)
    assert edge["answered_by"] == "surrogate"
    for factor in (0.5, 0.3):
        far = _predict(St=lo * factor, **case)
        assert far["N_max"] > 1.0  # above the floor: the slope is the law's
        assert far["answered_by"].startswith("closed form")
        assert far["extrapolation_rule"] == law.surrogate.rule
        slope = math.log(far["N_max"] / edge["N_max"]) / math.log(factor)
        assert slope == pytest.approx(e_low, abs=1e-9)
        assert far["local_exponents"]["St"] == pytest.approx(e_low, abs=1e-6)
        assert far["design_distance"]["outside_range"]["St"] == pytest.approx(-math.log(factor))
    # the laboratory's St ~ 6e-5 (four decades out): the same rule, not the centre's slope
    args = (case["Co"], case["D"], case["phi"], case["rho_s"], case["W"])
    lab = laws.n_max(6e-5, *args, law=law, floor=False)
    at_edge = laws.n_max(lo, *args, law=law, floor=False)
    assert math.log(lab / at_edge) / math.log(6e-5 / lo) == pytest.approx(e_low, abs=1e-9)
    top = _predict(St=hi, **case)
    above = _predict(St=hi * 10, **case)
    assert math.log(above["N_max"] / top["N_max"]) / math.log(10) == pytest.approx(e_high)
    # the further out, the wider the interval
    sd = [_predict(St=lo * f, **case)["uncertainty"]["sd_ln_N_max"] for f in (1, 0.5, 0.3)]
    assert sd[0] < sd[1] < sd[2]


def test_every_floclab_prediction_states_its_uncertainty_and_distance(law):
    p = _predict(St=0.1, Co=5e-4, D=0.1, phi=0.0654, rho_s=1.0, W=0.0, N=50)
    u = p["uncertainty"]
    assert u["N_max_95"][0] < p["N_max"] < u["N_max_95"][1]
    assert u["N_max_one_run_95"][0] < u["N_max_95"][0] < u["N_max_95"][1] < u["N_max_one_run_95"][1]
    assert u["b_95"][0] < p["b"] < u["b_95"][1] < 0
    assert u["D_f_eq_95"][0] < p["D_f_eq"] < u["D_f_eq_95"][1]
    # the paper case is a design point (one-at-a-time): distance ~0
    assert p["design_distance"]["nearest_design_point"] < 0.01
    assert p["design_distance"]["outside_range"] == {}
    mid = _predict(St=0.5, Co=3e-3, D=0.07, phi=0.02, rho_s=2.0, W=1.0)
    assert 0 < mid["design_distance"]["nearest_design_point"] < 5
    lab = laws.predict({"physical": {"G": 35, "D_p": 7e-6, "c": 0.05}, "law": "floclab"})
    assert lab["answered_by"].startswith("closed form")
    assert set(lab["design_distance"]["outside_range"]) >= {"St", "phi"}
    lo, hi = lab["uncertainty"]["D_f_eq_um_95"]
    assert lo <= lab["D_f_eq_um"] <= hi
    # the paper's law answers as before, and says who answered
    assert (
        laws.predict(
            {"dimensionless": {"St": 0.1, "Co": 5e-4, "D": 0.1, "phi": 0.0654, "rho_s": 1}}
        )["answered_by"]
        == "power law"
    )


def test_the_interval_at_a_design_point_is_its_seeds_standard_error_or_so(law, oat):
    """The paper case (30 runs of the sweeps): the interval of the ensemble mean there is of
    the order of its own runs' standard error (neighbours narrow it), not the ~0 of a process
    that interpolates the seeds' noise (Matern's white noise alone sits at its bound)."""
    runs = equilibrium.run_estimates(oat)
    n_case = int(validation._paper_case_mask(runs).sum())
    se = law.surrogate.run_sd_n_max / math.sqrt(n_case)
    p = _predict(St=0.1, Co=5e-4, D=0.1, phi=0.0654, rho_s=1.0, W=0.0, N=50)
    assert se / 3 < p["uncertainty"]["sd_ln_N_max"] < 1.5 * se


def test_paper_case_held_out_within_15_percent(records, oat, law):
    """The paper case's runs held out (its sweep point left out of training)."""
    runs = equilibrium.run_estimates(oat)
    case = validation._paper_case_mask(runs)
    assert case.sum() >= 3
    sim = 50.0 / runs.n_f_eq[case].mean()
    rest = [r for r, c in zip(oat, case) if not c]
    held = fit_floclab_law(records, oat_records=rest, n_boot=0, hyper=hyperparameters(law))
    x = {k: v[case][:1] for k, v in runs.inputs.items()}
    got = math.exp(float(validation.box_log_n_max(held, x, runs.N[case][:1])[0]))
    assert abs(got / sim - 1) <= validation.TARGET_PAPER_CASE


def _cv_share(cv, records, region):
    runs = equilibrium.run_estimates(records)
    fig = validation.figures(cv["log_n_max"], runs.log_n_max, runs.inputs, runs.N)
    return fig[region]


def _cv_b(cv, records):
    return validation.b_figures(cv["log_b"], equilibrium.run_estimates(records))


#: the shipped law's figures on the shipped records (docs/analysis.md "The shipped law and
#: how far to trust it"): cross-validated share within +-30 % (rms ln N_max) overall and by
#: region with the seed-to-seed ceiling, |b|, the one-at-a-time runs held out
RECORD = {
    "all": (0.66, 0.38),
    "b": 0.68,
    "oat_held_out": 0.88,
}
#: regions below the 80 % target: their figure and seed-to-seed ceiling
SHORT_OF_TARGET = {
    "St < 1/4": "65 % (ceiling 81 %)",
    "St >= 1/4": "66 % (ceiling 83 %)",
    "W < 1/pi": "51 % (ceiling 79 %)",
    "W >= 1/pi": "69 % (ceiling 83 %)",
    "N < 10": "74 % (ceiling 82 %)",
    "10 <= N < 50": "70 % (ceiling 82 %)",
    "N >= 50": "56 % (ceiling 82 %)",
}


def test_cross_validated_b_stays_near_its_record(cv, records):
    """|b| held out: a regression of more than 2 points below the documented figure fails."""
    fig = _cv_b(cv, records)
    assert fig["n_runs"] > 1300
    assert fig["share_within_30pct"] >= RECORD["b"] - 0.02


@pytest.mark.xfail(
    strict=True,
    reason=f"{RECORD['b']:.0%} of cross-validated runs' |b| within +-30 % (target 75 %; "
    "docs/analysis.md)",
)
def test_cross_validated_b_within_30_percent_for_three_quarters(cv, records):
    assert _cv_b(cv, records)["share_within_30pct"] >= validation.TARGET_B


def test_cross_validated_n_max_beats_the_old_law_and_stays_near_its_record(cv, records):
    """N_max held out (the squared-exponential surrogate of main 8a02833 had 62 %, rms 0.51,
    on the records before n_f_eq): a regression of more than 2 points below the documented
    figure fails here."""
    share, rms = RECORD["all"]
    fig = _cv_share(cv, records, "all")
    assert fig["n_runs"] == len(records)
    assert fig["share_within_30pct"] >= share - 0.02
    assert fig["rms_log"] <= rms + 0.02


@pytest.mark.xfail(
    strict=True,
    reason=f"{RECORD['all'][0]:.0%} of cross-validated runs within +-30 % (target 85 %); "
    "the records' seed-to-seed ceiling is 82 % (docs/analysis.md)",
)
def test_cross_validated_n_max_reaches_85_percent(cv, records):
    assert _cv_share(cv, records, "all")["share_within_30pct"] >= validation.TARGET_OVERALL


@pytest.mark.parametrize(
    "region",
    [
        pytest.param(
            r,
            marks=pytest.mark.xfail(strict=True, reason=f"{r}: {SHORT_OF_TARGET[r]} within +-30 %"),
        )
        if r in SHORT_OF_TARGET
        else r
        for r in validation.REGIONS
        if r != "all"
    ],
)
def test_cross_validated_n_max_in_each_region(cv, records, region):
    assert _cv_share(cv, records, region)["share_within_30pct"] >= validation.TARGET_REGION


def test_noise_ceiling_is_what_seed_scatter_allows(records):
    """Window means as recorded: 86 % on the settled records; the estimates the law is
    fitted on (n_f_eq: the capped runs' last-quarter means, docs/analysis.md "The
    equilibrium of a capped run") 82 % (their free-fit asymptotes gave 77 %)."""
    raw = validation.noise_ceiling(equilibrium.run_estimates(records, correct=False))
    assert raw["all"]["share_within_30pct"] == pytest.approx(0.859, abs=0.01)
    corrected = validation.noise_ceiling(equilibrium.run_estimates(records))
    assert corrected["all"]["share_within_30pct"] == pytest.approx(0.819, abs=0.01)
    assert corrected["W < 1/pi"]["share_within_30pct"] == pytest.approx(0.787, abs=0.01)


@pytest.fixture(scope="module")
def oat_report(records, oat, law):
    return validation.oat_figures(law, records, oat, hyper=hyperparameters(law))


def test_one_at_a_time_runs_held_out_stay_near_their_record(oat_report):
    """Each sweep point held out in turn (the sweeps train the law): 85 % with the RBF
    surrogate, the documented figure with the shipped one."""
    assert oat_report["held_out"]["all"]["share_within_30pct"] >= RECORD["oat_held_out"] - 0.02


@pytest.mark.xfail(
    strict=True,
    reason=f"{RECORD['oat_held_out']:.0%} of the one-at-a-time runs held out within +-30 % "
    "(target 90 %)",
)
def test_one_at_a_time_runs_held_out_reach_90_percent(oat_report):
    assert oat_report["held_out"]["all"]["share_within_30pct"] >= validation.TARGET_OAT


@pytest.mark.xfail(
    strict=True,
    reason="the law's local exponents at the paper case: 1 of 6 inside the one-at-a-time "
    "intervals (Co); the sweeps' own slopes next to the paper case lie outside 5 of them "
    "(test below)",
)
def test_local_exponents_inside_the_one_at_a_time_intervals(oat_report):
    rows = oat_report["local_exponents"].values()
    assert all(r["inside"] for r in rows)


def test_the_sweeps_own_local_slopes_lie_outside_their_secant_intervals(oat):
    """The response curves: between the values next to the paper case the sweeps' runs
    themselves slope outside the one-at-a-time (secant) intervals for every input but Co
    (docs/analysis.md), so a law that follows the runs cannot put its local exponents
    inside them."""
    from floclab.engine.campaign.design import oat_exponents

    ex = oat_exponents(oat, n_boot=500, seed=0)["N_max"]
    near = sweeps.sweep_differences(laws.paper_law(), oat)
    outside = {k for k in laws.INPUTS if not ex[k]["ci"][0] <= near[k]["sweep"] <= ex[k]["ci"][1]}
    assert outside == {"St", "D", "phi", "rho_s", "W1"}
    # the sweeps' slope is what the runs say, whatever the law (this one: the paper's)
    assert near["St"]["sweep"] == pytest.approx(0.64, abs=0.01)
    assert near["St"]["ci"][0] > ex["St"]["ci"][1]


def test_law_follows_the_sweeps_near_the_paper_case_and_along_them(law, oat, oat_report):
    """The law's slopes between the values next to the paper case within 0.4 of the
    sweeps' (in sample: the sweeps train it), and along the whole sweeps (the sweeps'
    estimator) within 0.4 of the one-at-a-time exponents, inside the intervals for St,
    Co and W+1 (docs/analysis.md)."""
    from floclab.engine.campaign.design import oat_exponents

    for k, r in oat_report["local_differences"].items():
        assert r["law"] == pytest.approx(r["sweep"], abs=0.4), k
    ex = oat_exponents(oat, n_boot=500, seed=0)["N_max"]  # as engine.laws.validation
    along = sweeps.sweep_exponents(law, oat)
    for k in laws.INPUTS:
        assert along[k] == pytest.approx(ex[k]["value"], abs=0.4), k
    for k in ("St", "Co", "W1"):
        assert ex[k]["ci"][0] <= along[k] <= ex[k]["ci"][1], k
