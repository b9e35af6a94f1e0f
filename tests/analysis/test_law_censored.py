"""floclab's law: the censored (Tobit) fit of N_max against the exclusion refit.

Synthetic campaigns drawn from a known power law, observed through a finite
box, so the true exponents are known: the censored fit must recover them,
and the exclusion refit (engine.laws.refit_law) must show the flattening
that made the first hypercube trial refit Co at 0.02. The box saturates
softly, as the one-at-a-time runs show (paper case, St = 2.3: the law's
N_max 49 of N = 50 particles gives N_f,min = 1.48, not 1; St = 9, the law's
118: N_f,min = 1.2): the observed N_max is the p-norm soft minimum of the
law's and N (p = 2), and the soft maximum of that and 1.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from floclab.engine import laws
from floclab.engine.law_forms import censored_power_fit, fit_floclab_law
from floclab.engine.sweep import expand

TRUE = {"St": 0.65, "Co": 0.58, "D": -2.9, "phi": 0.39, "rho_s": -0.49, "W1": -0.38}
PREFACTOR = 8.5
SIGMA = 0.15
#: softness of the box's bounds (p of the p-norm)
SOFT = 2.0


def _campaign(n_points: int, seed: int) -> list[dict]:
    """Records of a Table-1 hypercube (one seed per point) from the TRUE law in a box."""
    rng = np.random.default_rng(seed)
    out = []
    for scene in expand({"base": {"t_end": 200}, "lhs": {"n": n_points, "seed": seed}}):
        x = {
            "St": scene.St,
            "Co": scene.Co,
            "D": scene.D,
            "phi": scene.volume_fraction,
            "rho_s": scene.rho_s,
            "W1": scene.W + 1,
        }
        ln_nmax = math.log(PREFACTOR) + sum(TRUE[k] * math.log(x[k]) for k in TRUE)
        nmax = math.exp(ln_nmax + SIGMA * rng.standard_normal())
        N = scene.n_particles
        # the box: at least one floc, at most N, approached softly
        seen = (nmax**-SOFT + N**-SOFT) ** (-1 / SOFT)
        seen = (seen**SOFT + 1.0) ** (1 / SOFT)
        n_f_min = min(max(N / seen, 1.0), float(N))
        out.append(
            {
                "St": scene.St,
                "Co": scene.Co,
                "D": scene.D,
                "phi": scene.volume_fraction,
                "rho_s": scene.rho_s,
                "W": scene.W,
                "N": N,
                "n_f_min": n_f_min,
                "b": -0.1 * scene.St**0.3,
                "seed": 0,
            }
        )
    return out


@pytest.fixture(scope="module")
def records():
    return _campaign(400, seed=3)


def test_the_box_censors_a_large_share_of_the_hypercube(records):
    nmin = np.array([r["n_f_min"] for r in records])
    N = np.array([r["N"] for r in records])
    near_cap = np.mean(nmin <= 2.0)
    near_floor = np.mean(nmin >= 0.8 * N)
    # the premise of the fix: a third or more of Table 1 is near a bound
    assert near_cap + near_floor > 0.3


def test_exclusion_refit_flattens_the_exponents(records):
    law = laws.refit_law(records, n_boot=0)
    # dropping the runs at the bounds selects on N_max: Co and St lose most of their slope
    assert law.n_max.exponents["Co"] < 0.5 * TRUE["Co"]
    assert law.n_max.exponents["St"] < 0.5 * TRUE["St"]


def test_censored_fit_recovers_the_true_exponents(records):
    cols = laws.records_to_columns(records)
    power, info = censored_power_fit(cols, n_boot=40)
    for k, v in TRUE.items():
        assert power.exponents[k] == pytest.approx(v, abs=0.12), k
        lo, hi = power.exponents_ci[k]
        assert lo <= power.exponents[k] <= hi
    assert power.prefactor == pytest.approx(PREFACTOR, rel=0.35)
    assert info["sigma_log"] == pytest.approx(SIGMA, rel=0.3)
    assert info["n_censored_at_cap"] + info["n_censored_no_aggregation"] > 0.3 * len(records)


def test_floclab_law_predicts_the_campaign_within_30_percent(records):
    law = fit_floclab_law(records, n_boot=0)
    cols = laws.records_to_columns(records)
    args = [cols[k] for k in ("St", "Co", "D", "phi", "rho_s", "W")]
    pred = laws.n_max(*args, N=cols["N"], law=law)
    sim = cols["N"] / cols["n_f_min"]
    share = np.mean(np.abs(pred / sim - 1) <= 0.3)
    # scatter sigma = 0.15 puts ~95 % of the uncensored runs within +-30 %
    assert share > 0.85
    refit = laws.refit_law(records, n_boot=0)
    pred_refit = laws.n_max(*args, N=cols["N"], law=refit)
    assert share > np.mean(np.abs(pred_refit / sim - 1) <= 0.3)
