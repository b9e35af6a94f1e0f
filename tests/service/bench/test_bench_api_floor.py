"""``floclab bench api --floor``: the bare FastAPI floor beside floclab's server,
its routes of the same shapes, and the ratios printed from one run."""

from __future__ import annotations

import json
import math
import os
import sqlite3
import subprocess
import sys

import pytest
from fastapi.testclient import TestClient
from floclab.service.bench import api as bench_api
from floclab.service.bench import floor


def test_the_floor_answers_the_shapes_of_floclabs_routes(tmp_path):
    """A pydantic predict body and three numbers back; a submission that commits
    one row (WAL, synchronous=FULL) and answers 201 with a Location; one row
    read by its key, 404 for an unknown one; a malformed body 422 as FastAPI's."""
    with TestClient(floor.create_app(tmp_path)) as http:
        answer = http.post(
            "/processes/predict/execution", json={"inputs": bench_api.PREDICT_README}
        )
        assert answer.status_code == 200
        values = answer.json()["D_f_um"]
        assert len(values) == 3 and all(math.isfinite(v) for v in values)
        assert values[0] == pytest.approx(7.0)  # D_p at t = 0
        bad = dict(bench_api.PREDICT_README, physical={"G": 35})
        assert http.post("/processes/predict/execution", json={"inputs": bad}).status_code == 422

        made = http.post(
            "/processes/simulate/execution",
            json={"inputs": bench_api.PROBE_SCENE},
            headers={"Prefer": "respond-async"},
        )
        assert made.status_code == 201
        job_id = made.json()["jobID"]
        assert made.headers["Location"] == f"/jobs/{job_id}"
        status = http.get(f"/jobs/{job_id}")
        assert status.status_code == 200 and status.json()["status"] == "accepted"
        assert http.get("/jobs/no-such-job").status_code == 404
    with sqlite3.connect(tmp_path / "floor.sqlite") as conn:
        assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        (inputs,) = conn.execute("SELECT inputs FROM jobs WHERE id = ?", (job_id,)).fetchone()
    assert json.loads(inputs) == bench_api.PROBE_SCENE  # committed, durable


def test_the_floors_prediction_with_floclabs_law_is_floclabs(tmp_path):
    """With ``"law": "floclab"`` the floor answers the engine's own prediction, the
    one floclab's service answers (its surrogate, uncertainty and all): the ratio
    of predict-floclab is what the service adds to the same law."""
    from floclab.service.settings import Settings
    from floclab.service.web.app import create_app

    body = {"inputs": bench_api.PREDICT_FLOCLAB}
    with TestClient(floor.create_app(tmp_path / "floor")) as http:
        bare = http.post("/processes/predict/execution", json=body)
    settings = Settings(data_dir=tmp_path / "floclab", workers=0)
    with TestClient(create_app(settings)) as http:
        served = http.post("/processes/predict/execution", json=body)
    assert bare.status_code == served.status_code == 200
    assert bare.json() == served.json()
    assert bare.json()["answered_by"] == "surrogate" and "uncertainty" in bare.json()


def test_floor_ratios_divide_floclabs_cpu_by_the_floors_and_the_history_by_the_fresh():
    rows = [
        {"scenario": "status", "server": "this", "clients": 1, "server_cpu_ms": 1.2},
        {"scenario": "status", "server": "this+500", "clients": 1, "server_cpu_ms": 1.3},
        {"scenario": "status", "server": "floor", "clients": 1, "server_cpu_ms": 0.4},
        {"scenario": "list", "server": "this", "clients": 1, "server_cpu_ms": 2.0},
        {"scenario": "list", "server": "this+500", "clients": 1, "server_cpu_ms": 2.1},
    ]
    ratios = {r["scenario"]: r for r in bench_api.floor_ratios(rows, 500)}
    assert ratios["status"]["against"] == "floor"
    assert ratios["status"]["ratio"] == pytest.approx(3.0)
    assert ratios["list"]["against"] == "this+500"
    assert ratios["list"]["ratio"] == pytest.approx(1.05)
    text = bench_api.format_floor_ratios(list(ratios.values()))
    assert "status" in text and "3.00" in text and "1.05" in text
    # without a history there is nothing to hold the list against
    assert [r["scenario"] for r in bench_api.floor_ratios(rows, 0)] == ["status"]


@pytest.mark.slow
@pytest.mark.needs_tool("wrk", install="apt-get install -y wrk")
def test_bench_api_floor_runs_the_three_servers_and_prints_the_ratios():
    """The whole benchmark, small: floclab's server, its twin with 3 000 more
    jobs and the floor, runs alternated; a ratio for each floor pair and for
    the list with the history, each the quotient of the rows it names."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("FLOCLAB_")}
    done = subprocess.run(
        [sys.executable, "-m", "floclab.service.cli.main", "bench", "api", "--floor"]
        + ["--history", "3000", "--concurrency", "1", "--duration", "1", "--repeat", "1"]
        + ["--json"],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr
    figures = json.loads(done.stdout)
    assert [t["name"] for t in figures["targets"]] == ["this", "this+3000", "floor"]
    rows = figures["phases"][0]["rows"]
    by = {(r["scenario"], r["server"]): r for r in rows}
    assert set(by) == {
        *(
            (s, server)
            for s in ("predict-readme", "predict-floclab", "status", "submit")
            for server in ("this", "floor")
        ),
        ("list", "this"),
        ("list", "this+3000"),
    }
    for row in rows:
        assert row["requests"] >= 50 and 0 < row["server_cpu_ms"] < 1000
    ratios = {r["scenario"]: r for r in figures["floor_ratios"]}
    assert set(ratios) == {"predict-readme", "predict-floclab", "submit", "status", "list"}
    for name in ("predict-readme", "predict-floclab", "submit", "status"):
        r = ratios[name]
        assert r["against"] == "floor"
        mine, theirs = by[(name, "this")], by[(name, "floor")]
        assert r["ratio"] == pytest.approx(mine["server_cpu_ms"] / theirs["server_cpu_ms"])
    assert ratios["list"]["against"] == "this+3000"
    assert ratios["list"]["ratio"] == pytest.approx(
        by[("list", "this+3000")]["server_cpu_ms"] / by[("list", "this")]["server_cpu_ms"]
    )
