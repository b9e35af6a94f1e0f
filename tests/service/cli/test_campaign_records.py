"""`floclab campaign-records` on a tiny real campaign: a sweep whose runs were made by
the simulate process and stored as the service stores them (SQLite + H5MD files).

The records recomputed from the trajectories must be the service's records
(service.store.sweeps.sweep_records) field for field, and with ``--cap`` the
records of the same sweep run with the lower cap.
"""

from __future__ import annotations

import json

import pytest
from floclab.engine.campaign.design import read_records_csv, write_records_csv
from floclab.engine.campaign.sweep import expand
from floclab.service.cli.records import campaign_records
from floclab.service.processes.base import JobContext
from floclab.service.processes.simulate import execute
from floclab.service.store import db
from floclab.service.store.jobs import JobStore
from floclab.service.store.sweeps import sweep_records, sweep_table, table_csv

BASE = {"N": 30, "D": 0.1, "St": 0.1, "t_end": 4.0}


def _campaign(data, t_max: float) -> tuple[JobStore, str]:
    """A 2-point x 2-seed sweep run through the simulate process into ``data``."""
    data.mkdir(parents=True, exist_ok=True)
    url = f"sqlite:///{data / 'floclab.sqlite'}"
    db.migrate(url)
    store = JobStore(url)
    request = {
        "base": {**BASE, "settle": {"t_max": t_max, "every": 2.0}},
        "grid": {"Co": [5e-4, 2e-3]},
        "seeds": [0, 3],
    }
    sweep, _ = store.submit("sweep", request)
    assert store.claim("w").id == sweep.id
    scenes = [s.model_dump(mode="json") for s in expand(request)]
    for kid in store.spawn_children(sweep.id, "w", [("simulate", s) for s in scenes]):
        assert store.claim("w").id == kid.id
        ctx = JobContext(job_id=kid.id, data_dir=data, store=store, worker_id="w")
        assert store.complete(kid.id, "w", execute(kid.inputs, ctx))
    return store, sweep.id


@pytest.fixture(scope="module")
def campaigns(tmp_path_factory):
    root = tmp_path_factory.mktemp("campaigns")
    out = {}
    for t_max in (8.0, 6.0):
        store, job = _campaign(root / f"cap{t_max:g}", t_max)
        records = sweep_records(store, job)
        table = sweep_table(store, job)
        store.close()
        like = root / f"cap{t_max:g}.csv"
        write_records_csv(like, records, header={"campaign_job": job, "request": "{}"})
        out[t_max] = (root / f"cap{t_max:g}", like, records, table)
    return out


def _without(recs, *keys):
    return [{k: v for k, v in r.items() if k not in keys} for r in recs]


def test_the_records_from_the_trajectories_are_the_services_records(campaigns):
    data, like, records, _ = campaigns[8.0]
    assert any(r["capped"] for r in records) and any(r["t_run"] > 6.0 for r in records)
    again, header = campaign_records(data, like, command="test")
    assert again == records  # every field, wall time and job id included
    assert header["runs"] == f"{len(records)} records; 0 failed"
    assert json.loads(header["request"]) == {}


def test_a_lower_cap_gives_the_records_of_the_campaign_run_with_it(campaigns, tmp_path):
    data, like, _, _ = campaigns[8.0]
    _, _, direct, _ = campaigns[6.0]
    capped, header = campaign_records(data, like, t_cap=6.0, command="test")
    assert _without(capped, "wall_s", "job_id") == _without(direct, "wall_s", "job_id")
    assert "t = 6" in header["records_from"]
    out = tmp_path / "new.csv"
    write_records_csv(out, capped, header=header)
    assert len(read_records_csv(out)[0]) == len(direct)


def test_a_csv_that_names_no_sweep_is_refused(tmp_path, campaigns):
    data, _, _, _ = campaigns[8.0]
    bare = tmp_path / "bare.csv"
    write_records_csv(bare, [], header={"command": "x"})
    with pytest.raises(SystemExit, match="campaign_job"):
        campaign_records(data, bare, command="test")


def test_the_sweep_table_gives_each_points_equilibrium_estimate(campaigns):
    _, _, records, table = campaigns[8.0]
    by_id = {r["job_id"]: r for r in records}
    for point in table["points"]:
        eq = [by_id[i]["n_f_eq"] for i in point["job_ids"]]
        assert point["n_f_eq"]["mean"] == pytest.approx(sum(eq) / len(eq))
        assert point["n_f_eq"]["n"] == len(eq)
    assert "n_f_eq_mean" in table_csv(table).splitlines()[0].split(",")
