"""Declared outputs, results keyed by them, files as links, respond-sync limits.

In-process (TestClient, ``workers=0``, as tests/service/web/api/test_api.py): the
process descriptions, the results document of a run executed here and the
synchronous-execution refusals (over the cost limit, no worker). The synchronous
execution that succeeds needs a worker and is tested end to end with OWSLib
(tests/service/web/test_ogc_clients.py); the HTML pages are
tests/service/web/html/test_pages.py's.
"""

from __future__ import annotations

import pytest
from floclab.service.processes import PROCESSES

from tests.service.web.api.test_api import (
    ASYNC,
    SMALL_SCENE,
    assert_problem,
    client,
    make_settings,
    run_queued_job,
    settings,
    submit,
)
from tests.service.web.html.test_pages import BROWSER

__all__ = ["client", "settings"]  # fixtures imported from test_api

SYNC = {"Prefer": "respond-sync"}


def test_every_process_declares_its_outputs(client):
    for process_id, process in PROCESSES.items():
        doc = client.get(f"/processes/{process_id}").json()
        assert set(doc["outputs"]) == set(process.outputs), process_id
        assert "result" not in doc["outputs"]
        for name, out in doc["outputs"].items():
            assert out["title"] and out["schema"], (process_id, name)
    traj = client.get("/processes/simulate").json()["outputs"]["trajectory"]["schema"]
    assert traj == {
        "type": "string",
        "contentEncoding": "binary",
        "contentMediaType": "application/x-hdf5",
    }


def test_predict_results_are_keyed_by_its_declared_outputs(client):
    body = {"inputs": {"physical": {"G": 35.0, "D_p": 7e-6, "c": 0.05}}}
    r = client.post("/processes/predict/execution", json=body, headers=SYNC)
    assert r.status_code == 200 and r.headers["preference-applied"] == "respond-sync"
    declared = set(client.get("/processes/predict").json()["outputs"])
    assert set(r.json()) <= declared and {"D_f_um", "t_s", "N_max"} <= set(r.json())


@pytest.mark.slow
def test_run_results_are_keyed_by_outputs_and_link_the_trajectory(client, settings):
    job = submit(client, {"N": 8, "t_end": 3.0, "seed": 3})["jobID"]
    assert run_queued_job(client, settings, job) == "successful"
    results = client.get(f"/jobs/{job}/results").json()
    declared = client.get("/processes/simulate").json()["outputs"]
    assert set(results) == set(declared)
    link = results["trajectory"]
    assert link["href"] == f"http://testserver/jobs/{job}/trajectory"
    assert link["type"] == "application/x-hdf5" and link["rel"] == "enclosure"
    r = client.get(link["href"])
    assert r.status_code == 200 and r.content[:8] == b"\x89HDF\r\n\x1a\n"
    assert results["n_particles"] == 8 and results["summary"]["n_f"][0] == 8
    # the job's status and results as HTML: the report's page of the run
    for path, headers in (
        (f"/jobs/{job}", {"Accept": BROWSER}),
        (f"/jobs/{job}?f=html", {}),
        (f"/jobs/{job}/results", {"Accept": BROWSER}),
    ):
        r = client.get(path, headers=headers)
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/html"), path
        assert "<h1>Run" in r.text and f"/jobs/{job}/trajectory" in r.text
    assert client.get(f"/jobs/{job}").headers["content-type"].startswith("application/json")


def test_unknown_output_ids_are_refused(client):
    r = client.post(
        "/processes/simulate/execution",
        json={"inputs": SMALL_SCENE, "outputs": {"result": {}}},
        headers=ASYNC,
    )
    body = assert_problem(r, 422)
    assert "result" in body["detail"] and "trajectory" in body["detail"]


def test_respond_sync_over_the_cost_limit_is_queued_and_says_why(tmp_path):
    from fastapi.testclient import TestClient
    from floclab.engine.dem.scene import Scene
    from floclab.service.web.app import create_app

    scene = Scene(**SMALL_SCENE)
    cost = scene.n_particles * scene.n_steps  # N x time steps
    settings = make_settings(tmp_path, max_sync_particle_steps=cost - 1, workers=0)
    with TestClient(create_app(settings)) as c:
        r = c.post("/processes/simulate/execution", json={"inputs": SMALL_SCENE}, headers=SYNC)
        assert r.status_code == 201 and "preference-applied" not in r.headers
        info = r.json()
        assert r.headers["location"] == f"/jobs/{info['jobID']}"
        assert info["status"] == "accepted"
        assert f"costs {cost} particle-steps" in info["message"]
        assert f"limit of {cost - 1}" in info["message"]
        assert "FLOCLAB_MAX_SYNC_PARTICLE_STEPS" in info["message"]
        # under the limit, but no worker to run it: queued, and said so
        small = {"N": 2, "D": 0.1, "t_end": 0.5}
        r = c.post("/processes/simulate/execution", json={"inputs": small}, headers=SYNC)
        assert r.status_code == 201 and "no worker" in r.json()["message"]
        # processes that only run asynchronously say so too
        sweep = {"base": {"N": 4, "t_end": 1.0}, "grid": {"Co": [1e-3]}}
        r = c.post("/processes/sweep/execution", json={"inputs": sweep}, headers=SYNC)
        assert r.status_code == 201 and "asynchronously only" in r.json()["message"]
