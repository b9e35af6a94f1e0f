"""The HTTP API in-process: every route, every error path, auth, idempotency.

The app runs with its real lifespan (migrations, job store, the paper's law)
through FastAPI's TestClient, with ``workers=0``: jobs stay queued unless a
test runs one itself with the back half's ``workers.run_one`` (in this
process, so the numba engine is compiled here once, or loaded from cache).
"""

from __future__ import annotations

import os
import time
import warnings
from pathlib import Path

import pytest

with warnings.catch_warnings():
    warnings.simplefilter("ignore")  # starlette's note about httpx2
    from fastapi.testclient import TestClient

from floclab.service.settings import Settings
from floclab.service.web.app import create_app

PROBLEM = "application/problem+json"
SMALL_SCENE = {"N": 10, "t_end": 2.0, "seed": 1}
PREDICT = {"physical": {"G": 35.0, "D_p": 7e-6, "c": 0.05, "rho_p": 2500.0}, "n_f": 2.5, "n_t": 11}
ASYNC = {"Prefer": "respond-async"}


def make_settings(tmp_path: Path, **overrides) -> Settings:
    values = dict(
        data_dir=tmp_path / "data",
        workers=0,
        max_particles=50,
        max_steps=2_000_000,
        max_sweep_runs=8,
        max_upload_bytes=20_000,
        max_trajectory_bytes=1_000_000,
    )
    values.update(overrides)
    return Settings(**values)


@pytest.fixture
def settings(tmp_path):
    return make_settings(tmp_path)


@pytest.fixture
def client(settings):
    with TestClient(create_app(settings)) as c:
        yield c


def submit(client, inputs=SMALL_SCENE, process="simulate", **headers):
    r = client.post(
        f"/processes/{process}/execution", json={"inputs": inputs}, headers={**ASYNC, **headers}
    )
    assert r.status_code == 201, r.text
    return r.json()


def assert_problem(r, status: int) -> dict:
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith(PROBLEM)
    body = r.json()
    assert body["status"] == status and body["title"] and body["type"]
    return body


def snapshot(client, settings) -> tuple[int, list[str]]:
    """Jobs in the database and the files of the data folder (names)."""
    total = client.get("/jobs").json()["numberMatched"]
    root = Path(settings.data_dir)
    files = sorted(str(p.relative_to(root)) for p in root.rglob("*"))
    return total, files


@pytest.fixture
def unchanged(client, settings):
    """Asserts, at the end of the test, that the database and data folder did not change."""
    before = snapshot(client, settings)
    yield
    assert snapshot(client, settings) == before


def run_queued_job(client, settings, job_id: str) -> str:
    """Claim the job and run it here, as a worker would."""
    from floclab.service.executors.runner import run_one

    store = client.app.state.store
    job = store.claim("test-worker")
    assert job is not None and job.id == job_id
    return run_one(store, job, "test-worker", settings)


# ------------------------------------------------------------------ landing
def test_landing_links_all_resolve(client):
    body = client.get("/").json()
    rels = {link["rel"] for link in body["links"]}
    assert {
        "self",
        "service-desc",
        "service-doc",
        "http://www.opengis.net/def/rel/ogc/1.0/conformance",
        "http://www.opengis.net/def/rel/ogc/1.0/processes",
        "http://www.opengis.net/def/rel/ogc/1.0/job-list",
    } <= rels
    for link in body["links"]:
        assert client.get(link["href"]).status_code == 200, link


def test_conformance_declares_core_and_job_list(client):
    classes = client.get("/conformance").json()["conformsTo"]
    assert "http://www.opengis.net/spec/ogcapi-processes-1/1.0/conf/core" in classes
    assert "http://www.opengis.net/spec/ogcapi-processes-1/1.0/conf/job-list" in classes


def test_health_reports_db_and_workers(client):
    body = client.get("/health").json()
    assert body["status"] == "ok" and body["db"] == "ok"
    assert body["workers"] == {"configured": 0, "alive": 0, "pids": [], "processes": []}


def test_an_api_only_instance_queues_again_the_jobs_of_lost_workers(tmp_path):
    """workers=0 starts no worker process, but its supervisor still requeues a job
    whose worker stopped renewing its lease (here: a claim with a 10 ms lease)."""
    settings = make_settings(tmp_path, supervisor_seconds=0.05)
    with TestClient(create_app(settings)) as client:
        job = submit(client)["jobID"]
        store = client.app.state.store
        assert store.claim("lost-worker", lease_seconds=0.01).id == job
        deadline = time.monotonic() + 20
        while store.get(job).status != "accepted" and time.monotonic() < deadline:
            time.sleep(0.05)
        back = store.get(job)
        assert back.status == "accepted" and "lost-worker stopped renewing" in back.message
        assert client.get("/health").json()["workers"]["processes"] == []


# ---------------------------------------------------------------- processes
def test_processes_list_and_descriptions(client):
    listing = client.get("/processes").json()
    ids = {p["id"] for p in listing["processes"]}
    assert {"simulate", "sweep", "fit-law", "calibrate", "predict"} <= ids
    for summary in listing["processes"]:
        described = client.get(f"/processes/{summary['id']}").json()
        assert described["inputSchema"]["type"] == "object"
        assert "async-execute" in described["jobControlOptions"]
    simulate = client.get("/processes/simulate").json()
    assert simulate["inputs"]["D"]["schema"]["minimum"] == 1e-4
    assert simulate["inputs"]["D"]["minOccurs"] == 0
    # simulate runs synchronously under a cost limit, asynchronously by default
    assert simulate["jobControlOptions"] == ["async-execute", "sync-execute", "dismiss"]
    predict = client.get("/processes/predict").json()["jobControlOptions"]
    assert predict == ["sync-execute", "async-execute", "dismiss"]
    assert "sync-execute" not in client.get("/processes/sweep").json()["jobControlOptions"]


def test_unknown_process_is_404(client, unchanged):
    body = assert_problem(client.get("/processes/nope"), 404)
    assert body["type"].endswith("/no-such-process") and "simulate" in body["detail"]
    assert_problem(client.post("/processes/nope/execution", json={"inputs": {}}), 404)


# ------------------------------------------------------------ bad requests
def test_bad_scene_names_each_field(client, unchanged):
    r = client.post(
        "/processes/simulate/execution",
        headers=ASYNC,
        json={"inputs": {"D": -1, "St": "fast", "N": 10, "bogus": 1}},
    )
    body = assert_problem(r, 422)
    fields = {e["field"]: e["message"] for e in body["errors"]}
    assert set(fields) == {"inputs.D", "inputs.St", "inputs.bogus"}
    assert "greater than or equal to 0.0001" in fields["inputs.D"]
    assert "number" in fields["inputs.St"]
    assert "inputs.D" in body["detail"]


def test_inconsistent_scene_gives_the_validator_sentence(client, unchanged):
    r = client.post(
        "/processes/simulate/execution", headers=ASYNC, json={"inputs": {"N": 10, "phi": 0.01}}
    )
    body = assert_problem(r, 422)
    assert body["errors"] == [
        {"field": "inputs", "message": "give exactly one of N or phi", "type": "value_error"}
    ]


@pytest.mark.parametrize("payload", [b'{"scene": {}}', b"[]"])
def test_malformed_bodies_are_422(client, unchanged, payload):
    r = client.post(
        "/processes/simulate/execution",
        content=payload,
        headers={**ASYNC, "Content-Type": "application/json"},
    )
    assert assert_problem(r, 422)["errors"]


def test_bad_predict_and_sweep_inputs(client, unchanged):
    r = client.post("/processes/predict/execution", json={"inputs": {"n_f": 2}})
    assert "give exactly one of 'physical' or 'dimensionless'" in assert_problem(r, 422)["detail"]
    r = client.post(
        "/processes/sweep/execution",
        headers=ASYNC,
        json={"inputs": {"base": {"N": 400, "t_end": 1}, "grid": {"D": [0.1]}}},
    )
    assert "sweep point 0" in assert_problem(r, 422)["detail"]
    # an initial floc beyond a float's range is an input error, not a 500 (OverflowError)
    physical = {"G": 35, "D_p": 7e-6, "c": 0.05}
    r = client.post(
        "/processes/predict/execution", json={"inputs": {"physical": physical, "D_0": 1e160}}
    )
    assert "D_0=1e+160 is too large" in assert_problem(r, 422)["detail"]


@pytest.mark.parametrize(
    "options, field",
    [
        ({"n_boot": 1e12}, "inputs.options.n_boot"),
        ({"n_boot": 10_001}, "inputs.options.n_boot"),
        ({"seed": "x"}, "inputs.options.seed"),
        ({"seed": 0.5}, "inputs.options.seed"),
        ({"law_id": "paper"}, "inputs.options.law_id"),
        ({"n_boot": 10, "bogus": 1}, "inputs.options.bogus"),
    ],
)
def test_fit_law_options_are_known_and_bounded(client, unchanged, options, field):
    r = client.post(
        "/processes/fit-law/execution",
        headers=ASYNC,
        json={"inputs": {"job_ids": ["a"], "options": options}},
    )
    assert [e["field"] for e in assert_problem(r, 422)["errors"]] == [field]


def test_fit_law_accepts_bounded_options(client):
    store = client.app.state.store  # a finished run to fit (fit-law refuses unknown ids)
    run = store.claim("w", lease_seconds=60) if submit(client) else None
    assert store.complete(run.id, "w", {"summary": {}})
    info = submit(
        client, {"job_ids": [run.id], "options": {"n_boot": 10_000, "seed": 7}}, process="fit-law"
    )
    job = client.app.state.store.get(info["jobID"])
    assert job.inputs["options"] == {"n_boot": 10_000, "seed": 7}


@pytest.mark.parametrize(
    "body, status, field",
    [
        (b'{"inputs": {"base": {"N": 10}, "grid": {"N": [1e400]}}}', 422, "inputs.grid.N.0"),
        (b'{"inputs": {"base": {"N": 10}, "grid": {"N": [10, -1e400]}}}', 422, "inputs.grid.N.1"),
        (b'{"inputs": {"base": {"N": 10}, "grid": {"Co": [NaN]}}}', 400, None),  # not JSON
        (
            b'{"inputs": {"base": {"N": 10, "t_end": 1}, "grid": {"substeps": [1e300]}}}',
            422,
            "inputs",
        ),
    ],
)
def test_sweep_grid_of_non_finite_or_huge_values_is_4xx(client, unchanged, body, status, field):
    r = client.post(
        "/processes/sweep/execution",
        content=body,
        headers={**ASYNC, "Content-Type": "application/json"},
    )
    problem = assert_problem(r, status)
    if field is not None:
        assert problem["errors"][0]["field"] == field


def test_bad_query_parameters_are_422(client):
    assert_problem(client.get("/jobs?status=lost"), 422)
    assert_problem(client.get("/jobs?limit=0"), 422)
    for query in (
        "offset=99999999999999999999",
        "offset=1000000001",
        "offset=-1",
        "limit=1001",
        "limit=99999999999999999999",
    ):
        body = assert_problem(client.get(f"/jobs?{query}"), 422)
        assert body["errors"][0]["field"] == f"query.{query.split('=')[0]}"
    assert client.get("/jobs?offset=1000000000&limit=1000").json()["numberReturned"] == 0
    job = submit(client)["jobID"]
    assert (
        assert_problem(client.get(f"/jobs/{job}/events?timeout=-1"), 422)["errors"][0]["field"]
        == "query.timeout"
    )


# ------------------------------------------------------------------ limits
@pytest.mark.parametrize(
    "process, inputs, limit",
    [
        ("simulate", {"N": 60, "t_end": 1}, "max_particles"),
        ("simulate", {"N": 10, "t_end": 1000, "dt": 4e-4}, "max_steps"),
        (
            "sweep",
            {"base": {"N": 10, "t_end": 1}, "grid": {"St": [0.1, 0.2, 0.3]}, "n_seeds": 3},
            "max_sweep_runs",
        ),
        # 2501 frames x 10 particles x 48 B = 1.2 MB of output frames > 1 MB
        (
            "simulate",
            {"N": 10, "t_end": 1, "output_interval": 0.0004, "dt": 4e-4},
            "max_trajectory_bytes",
        ),
        (
            "sweep",
            {
                "base": {"N": 10, "t_end": 1, "output_interval": 0.0004, "dt": 4e-4},
                "grid": {"Co": [1e-3]},
            },
            "max_trajectory_bytes",
        ),
    ],
)
def test_job_over_a_limit_is_413_with_the_limit(
    client, settings, unchanged, process, inputs, limit
):
    r = client.post(f"/processes/{process}/execution", json={"inputs": inputs}, headers=ASYNC)
    body = assert_problem(r, 413)
    assert body["limit"]["name"] == limit
    assert body["limit"]["maximum"] == getattr(settings, limit)
    assert body["limit"]["value"] > body["limit"]["maximum"]


def test_body_over_the_upload_limit_is_413(client, settings, unchanged):
    big = {"inputs": {**SMALL_SCENE, "padding": "x" * settings.max_upload_bytes}}
    r = client.post("/processes/simulate/execution", json=big, headers=ASYNC)
    body = assert_problem(r, 413)
    length = len(r.request.content)
    assert length > settings.max_upload_bytes
    assert body["limit"] == {
        "name": "max_upload_bytes",
        "value": length,
        "maximum": settings.max_upload_bytes,
    }

    def chunks():  # no Content-Length: counted while it streams
        yield b'{"inputs": {"N": 10, "pad": "'
        for _ in range(settings.max_upload_bytes // 1000 + 1):
            yield b"x" * 1000
        yield b'"}}'

    r = client.post(
        "/processes/simulate/execution",
        content=chunks(),
        headers={**ASYNC, "Content-Type": "application/json"},
    )
    limit = assert_problem(r, 413)["limit"]
    # no Content-Length: the value is what had arrived when the limit was crossed
    assert limit["name"] == "max_upload_bytes" and limit["maximum"] == settings.max_upload_bytes
    total = len(b"".join(chunks()))
    assert settings.max_upload_bytes < limit["value"] <= total


# -------------------------------------------------------- submit and list
def test_async_submission_gives_201_location_and_status(client):
    r = client.post("/processes/simulate/execution", json={"inputs": SMALL_SCENE}, headers=ASYNC)
    assert r.status_code == 201
    info = r.json()
    assert r.headers["location"] == f"/jobs/{info['jobID']}"
    assert r.headers["preference-applied"] == "respond-async"
    assert (
        info["status"] == "accepted"
        and info["processID"] == "simulate"
        and info["type"] == "process"
    )
    assert info["progress"] == 0 and info["created"] and "started" not in info
    again = client.get(r.headers["location"]).json()
    assert again["jobID"] == info["jobID"]
    rels = {link["rel"] for link in again["links"]}
    assert {"self", "monitor"} <= rels


@pytest.mark.parametrize(
    "process, status, message, parent, started",
    [
        ("simulate", "accepted", "queued", None, False),
        ("simulate", "accepted", "compiling: the engine", None, False),
        ("simulate", "successful", None, "a-sweep", True),
        ("sweep", "running", "3 of 5 runs finished", None, True),
        ("fit-law", "failed", "no runs", None, True),
    ],
)
def test_status_documents_are_what_the_status_model_serializes(
    process, status, message, parent, started
):
    """The routes build statusInfo as dicts (jobs.status_document) for speed: the
    same members, order, links and time format as the StatusInfo model writes."""
    import datetime as dt

    from floclab.service.store.records import JobRecord
    from floclab.service.web.api.jobs import status_document
    from floclab.service.web.api.links import job_links
    from floclab.service.web.api.models import Link, StatusInfo
    from pydantic_core import to_json

    now = dt.datetime(2026, 1, 2, 3, 4, 5, 678901, tzinfo=dt.UTC)
    job = JobRecord(
        id="0b9a2c5e-0000-4000-8000-000000000001",
        process=process,
        status=status,
        inputs={},
        outputs=None,
        message=message,
        progress=37.6,
        parent_id=parent,
        idempotency_key=None,
        attempts=1 if started else 0,
        max_attempts=3,
        worker_id=None,
        lease_expires=None,
        created=now,
        started=now + dt.timedelta(seconds=1) if started else None,
        finished=now + dt.timedelta(seconds=9) if status in ("successful", "failed") else None,
        updated=now + dt.timedelta(seconds=9),
    )
    model = StatusInfo(
        jobID=job.id,
        processID=job.process,
        status=job.status,  # type: ignore[arg-type]
        message=job.message,
        progress=38,
        created=job.created,
        started=job.started,
        finished=job.finished,
        updated=job.updated,
        parentID=job.parent_id,
        attempts=job.attempts,
        compiling=message is not None and message.startswith("compiling: "),
        links=[Link(**link) for link in job_links(job)],
    )
    assert to_json(status_document(job)) == model.model_dump_json().encode()


def test_async_only_process_is_queued_without_prefer(client):
    r = client.post("/processes/simulate/execution", json={"inputs": SMALL_SCENE})
    assert r.status_code == 201 and "preference-applied" not in r.headers
    assert r.json()["status"] == "accepted"


def test_predict_runs_inline_without_prefer_and_queues_with_it(client):
    r = client.post("/processes/predict/execution", json={"inputs": PREDICT})
    assert r.status_code == 200, r.text
    result = r.json()
    assert result["law"] == "paper" and len(result["t"]) == 11 and result["N_max"] >= 1
    assert client.get("/jobs").json()["numberMatched"] == 0  # no job for an inline run
    info = submit(client, PREDICT, process="predict")
    assert info["processID"] == "predict" and info["status"] == "accepted"


def test_idempotent_submission(client):
    first = submit(client, SMALL_SCENE, **{"Idempotency-Key": "run-1"})
    r = client.post(
        "/processes/simulate/execution",
        json={"inputs": SMALL_SCENE},
        headers={**ASYNC, "Idempotency-Key": "run-1"},
    )
    assert r.status_code == 201 and r.headers["idempotent-replayed"] == "true"
    assert r.json()["jobID"] == first["jobID"]
    assert client.get("/jobs").json()["numberMatched"] == 1
    other = {**SMALL_SCENE, "seed": 2}
    r = client.post(
        "/processes/simulate/execution",
        json={"inputs": other},
        headers={**ASYNC, "Idempotency-Key": "run-1"},
    )
    assert assert_problem(r, 409)["detail"].startswith("Idempotency-Key 'run-1' was already used")
    assert client.get("/jobs").json()["numberMatched"] == 1


def test_idempotency_key_of_a_sweep_run_is_not_the_clients(client, settings):
    sweep = submit(client, {"base": {"N": 5, "t_end": 0.5}, "n_seeds": 2}, process="sweep")["jobID"]
    child0 = {"N": 5, "t_end": 0.5, "seed": 0}
    mine = submit(client, child0, **{"Idempotency-Key": f"{sweep}/0"})["jobID"]
    assert run_queued_job(client, settings, sweep) == "detached"
    runs = client.get("/jobs", params={"parent": sweep}).json()
    assert runs["numberMatched"] == 2 and mine not in {j["jobID"] for j in runs["jobs"]}
    assert client.get(f"/jobs/{mine}").json().get("parentID") is None
    # the children's own keys cannot be sent
    key = client.app.state.store.children(sweep)[0].idempotency_key
    r = client.post(
        "/processes/simulate/execution",
        json={"inputs": child0},
        headers={**ASYNC, "Idempotency-Key": key},
    )
    assert assert_problem(r, 422)["errors"][0]["field"] == "header.idempotency-key"
    assert client.get("/jobs").json()["numberMatched"] == 4


def test_job_list_filters_and_pages(client):
    ids = [submit(client, {**SMALL_SCENE, "seed": s})["jobID"] for s in range(5)]
    submit(client, PREDICT, process="predict")
    client.delete(f"/jobs/{ids[0]}")

    page = client.get("/jobs", params={"processID": "simulate", "status": "accepted"}).json()
    assert page["numberMatched"] == 4 and {j["jobID"] for j in page["jobs"]} == set(ids[1:])
    assert client.get("/jobs?process=predict").json()["numberMatched"] == 1
    assert client.get("/jobs?status=dismissed&status=accepted").json()["numberMatched"] == 6

    seen, href = [], "/jobs?limit=2"
    while href:
        page = client.get(href).json()
        assert page["numberReturned"] == len(page["jobs"]) <= 2
        seen += [j["jobID"] for j in page["jobs"]]
        href = next((link["href"] for link in page["links"] if link["rel"] == "next"), None)
    assert len(seen) == 6 == len(set(seen))
    last = client.get("/jobs?limit=2&offset=4").json()
    assert {link["rel"] for link in last["links"]} == {"self", "prev"}


# -------------------------------------------------------- unknown and unready
@pytest.mark.parametrize(
    "method, suffix",
    [
        ("GET", ""),
        ("DELETE", ""),
        ("GET", "/results"),
        ("GET", "/trajectory"),
        ("GET", "/events"),
        ("GET", "/plots/nf.png"),
    ],
)
def test_unknown_job_is_404(client, unchanged, method, suffix):
    body = assert_problem(client.request(method, f"/jobs/no-such-job{suffix}"), 404)
    assert body["type"].endswith("/no-such-job") and "no-such-job" in body["detail"]


def test_results_trajectory_and_plots_wait_for_success(client):
    job = submit(client)["jobID"]
    for suffix in ("/results", "/trajectory", "/plots/nf.png"):
        body = assert_problem(client.get(f"/jobs/{job}{suffix}"), 404)
        assert body["type"].endswith("/result-not-ready")
    assert_problem(client.get(f"/jobs/{job}/plots/other.png"), 422)


def test_dismiss_queued_job(client):
    job = submit(client)["jobID"]
    r = client.delete(f"/jobs/{job}")
    assert r.status_code == 200 and r.json()["status"] == "dismissed"
    assert client.get(f"/jobs/{job}").json()["finished"]
    assert_problem(client.get(f"/jobs/{job}/results"), 410)
    assert client.delete(f"/jobs/{job}").json()["status"] == "dismissed"  # again: unchanged


def test_partial_trajectory_is_never_visible(client, settings):
    job = submit(client)["jobID"]
    store = client.app.state.store
    assert store.claim("test-worker").id == job  # running, nothing written yet
    folder = Path(settings.data_dir) / "trajectories"
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f".{job}.h5md.part").write_bytes(b"half a file")
    (folder / f"{job}.h5md").write_bytes(b"renamed but the job is not finished")
    assert_problem(client.get(f"/jobs/{job}/trajectory"), 404)


# -------------------------------------------------------------------- events
def test_events_stream_until_the_job_ends(client):
    job = submit(client)["jobID"]
    client.delete(f"/jobs/{job}")
    with client.stream("GET", f"/jobs/{job}/events") as r:
        assert r.headers["content-type"].startswith("text/event-stream")
        text = "".join(r.iter_text())
    assert "event: status" in text and '"status": "dismissed"' in text
    assert text.rstrip().splitlines()[-2] == "event: end"


def test_events_stream_is_bounded(client):
    job = submit(client)["jobID"]
    with client.stream("GET", f"/jobs/{job}/events", params={"timeout": 0.3, "interval": 0.1}) as r:
        text = "".join(r.iter_text())
    assert text.count("event: status") == 1 and "event: timeout" in text


# ---------------------------------------------------------------------- auth
def test_token_guards_every_write_and_leaves_reads_open(tmp_path):
    settings = make_settings(tmp_path, api_token="s3cret")
    with TestClient(create_app(settings)) as client:
        for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": "Basic s3cret"}):
            r = client.post(
                "/processes/simulate/execution",
                json={"inputs": SMALL_SCENE},
                headers={**ASYNC, **headers},
            )
            assert_problem(r, 401)
            assert r.headers["www-authenticate"].startswith("Bearer")
        assert_problem(client.post("/processes/predict/execution", json={"inputs": PREDICT}), 401)
        assert client.get("/jobs").json()["numberMatched"] == 0

        good = {"Authorization": "Bearer s3cret"}
        job = client.post(
            "/processes/simulate/execution", json={"inputs": SMALL_SCENE}, headers={**ASYNC, **good}
        ).json()["jobID"]
        assert_problem(client.delete(f"/jobs/{job}"), 401)
        assert client.get(f"/jobs/{job}").json()["status"] == "accepted"
        assert client.delete(f"/jobs/{job}", headers=good).json()["status"] == "dismissed"
        for path in ("/", "/processes", "/jobs", f"/jobs/{job}", "/laws", "/health"):
            assert client.get(path).status_code == 200, path


# ---------------------------------------------------------------------- laws
def test_paper_and_floclab_laws_are_always_there(client):
    laws = client.get("/laws").json()["laws"]
    assert [law["id"] for law in laws] == ["paper", "floclab"]
    law = client.get("/laws/paper").json()
    assert law["law"]["n_max"]["prefactor"] == 8.5
    assert law["law"]["b_low"]["exponents"]["St"] == 0.36
    assert "paper" in assert_problem(client.get("/laws/nope"), 404)["detail"]
    # floclab's law, shipped with the package, beside the paper's
    from floclab.engine.io import shipped

    ours = client.get("/laws/floclab").json()
    assert ours["law"] == shipped.floclab_law_document()["law"]
    co = ours["besidePaper"]["n_max"]["exponents"]["Co"]
    assert co["paper"] == 0.58 and co["value"] == ours["law"]["n_max"]["exponents"]["Co"]
    assert co["ci"][0] <= co["value"] <= co["ci"][1]
    comparison = client.get("/laws/comparison").json()
    assert [law["name"] for law in comparison["laws"]][:3] == [
        "paper",
        "one-at-a-time",
        "hypercube",
    ]


def test_shipped_laws_are_not_duplicated_by_a_restart(settings):
    for _ in range(2):
        with TestClient(create_app(settings)) as client:
            ids = [law["id"] for law in client.get("/laws").json()["laws"]]
            assert ids == ["paper", "floclab"]
            cals = [c["id"] for c in client.get("/calibrations").json()["calibrations"]]
            # the four laboratory-series calibrations and the two joint ones (floclab validate)
            assert len(cals) == len(set(cals)) == 6


# --------------------------------------------------------- a job run to its end
@pytest.mark.slow
def test_finished_simulation_serves_results_trajectory_and_plots(client, settings):
    h5py = pytest.importorskip("h5py")
    job = submit(client, {"N": 8, "t_end": 3.0, "seed": 3})["jobID"]
    assert run_queued_job(client, settings, job) == "successful"

    info = client.get(f"/jobs/{job}").json()
    assert info["status"] == "successful" and info["progress"] == 100
    rels = {link["rel"] for link in info["links"]}
    assert {"http://www.opengis.net/def/rel/ogc/1.0/results", "enclosure", "preview"} <= rels

    results = client.get(f"/jobs/{job}/results").json()
    assert results["n_particles"] == 8 and results["summary"]["n_f"][0] == 8

    r = client.get(f"/jobs/{job}/trajectory")
    assert r.status_code == 200 and r.headers["content-type"] == "application/x-hdf5"
    assert f'filename="{job}.h5md"' in r.headers["content-disposition"]
    path = Path(settings.data_dir) / "download.h5md"
    path.write_bytes(r.content)
    with h5py.File(path, "r") as f:
        assert f["particles/trajectory/position/value"].shape[1:] == (8, 3)
    # a data folder of an older version holds <job>.h5: still served
    stored = Path(settings.data_dir) / "trajectories" / f"{job}.h5md"
    assert stored.is_file()
    stored.rename(stored.with_suffix(".h5"))
    again = client.get(f"/jobs/{job}/trajectory")
    assert again.status_code == 200 and again.content == r.content
    stored.with_suffix(".h5").rename(stored)

    for name in ("nf", "sizes"):
        r = client.get(f"/jobs/{job}/plots/{name}.png")
        assert r.status_code == 200 and r.headers["content-type"] == "image/png"
        assert r.content.startswith(b"\x89PNG")
    assert sorted(os.listdir(Path(settings.data_dir) / "plots" / job)) == ["nf.png", "sizes.png"]


def test_a_job_lookup_of_a_sqlite_file_reads_on_the_event_loop(client):
    """GET /jobs/{id} on a SQLite file needs no read thread (deps.get_job reads inline);
    a job list still pages on the read threads."""
    job = submit(client)["jobID"]
    client.app.state.read_threads.shutdown(wait=True)  # no thread would take a read now
    r = client.get(f"/jobs/{job}")
    assert r.status_code == 200 and r.json()["jobID"] == job
    assert_problem(client.get("/jobs/no-such-job"), 404)


def test_a_job_lookup_on_the_event_loop_that_finds_the_file_locked_waits_in_a_thread(
    client, monkeypatch
):
    """The inline lookup (JobStore.get_nowait: a connection that waits 50 ms for
    a lock, not the 30 s busy timeout) must not stall the event loop on a
    locked file: when it gives up, GET /jobs/{id} waits in a read thread."""
    import sqlite3

    job = submit(client)["jobID"]
    store = client.app.state.store
    assert store.get_nowait(job).id == job
    assert store._reads.NOWAIT_TIMEOUT_S * 1000 < store._reads.busy_timeout_ms / 100
    threaded = []
    real_get = store.get

    def locked(job_id):
        raise sqlite3.OperationalError("database is locked")

    def get_in_thread(job_id):
        threaded.append(job_id)
        return real_get(job_id)

    monkeypatch.setattr(store, "get_nowait", locked)
    monkeypatch.setattr(store, "get", get_in_thread)
    r = client.get(f"/jobs/{job}")
    assert r.status_code == 200 and r.json()["jobID"] == job
    assert threaded == [job]
    assert_problem(client.get("/jobs/no-such-job"), 404)
