"""The shipped campaign records hold the figures docs/analysis.md quotes for them.

"The settled campaign" and "The equilibrium of a capped run": the shares
settled at t_end, settled in the end and capped, the particle-steps and the
cost multiplier of settling, and the equilibrium estimate of every record
(the window mean of a settled run, the last quarter's mean of a capped one).
"""

import pytest
from floclab.engine.campaign.design import CAMPAIGN_T_END, read_records_csv
from floclab.engine.io import shipped


def _records(name):
    return read_records_csv(shipped.data_path(name))[0]


def _figures(rows):
    at_end = sum(r["particle_steps"] * min(CAMPAIGN_T_END, r["t_run"]) / r["t_run"] for r in rows)
    total = sum(r["particle_steps"] for r in rows)
    return {
        "runs": len(rows),
        "settled_at_t_end": sum(r["t_run"] <= CAMPAIGN_T_END + 1e-9 for r in rows),
        "settled": sum(not r["unsettled"] for r in rows),
        "capped": sum(bool(r["capped"]) for r in rows),
        "G_particle_steps": total / 1e9,
        "multiplier": total / at_end,
    }


@pytest.mark.parametrize(
    "name, want",
    [
        (shipped.RECORDS, {"runs": 1500, "settled_at_t_end": 424, "settled": 863, "capped": 637}),
        (shipped.OAT_RECORDS, {"runs": 195, "settled_at_t_end": 102, "settled": 185, "capped": 10}),
    ],
)
def test_the_shares_settled_and_capped(name, want):
    got = _figures(_records(name))
    assert {k: got[k] for k in want} == want


def test_the_particle_steps_and_the_cost_of_settling():
    got = _figures(_records(shipped.RECORDS))
    assert got["G_particle_steps"] == pytest.approx(86.47, abs=0.01)
    assert got["multiplier"] == pytest.approx(2.47, abs=0.01)
    oat = _figures(_records(shipped.OAT_RECORDS))
    assert oat["G_particle_steps"] == pytest.approx(2.77, abs=0.01)
    assert oat["multiplier"] == pytest.approx(1.53, abs=0.01)


@pytest.mark.parametrize("name", [shipped.RECORDS, shipped.OAT_RECORDS])
def test_every_record_carries_its_equilibrium_estimate_by_its_rule(name):
    for r in _records(name):
        if r["capped"]:  # every unsettled shipped run is a capped one
            assert r["unsettled"] and r["eq_rule"] == "tail"
            assert 1.0 <= r["n_f_eq"] <= r["N"]
        else:
            assert not r["unsettled"] and r["eq_rule"] == "window"
            assert r["n_f_eq"] == r["n_f_min"]
