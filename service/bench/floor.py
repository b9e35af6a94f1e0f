"""The floor of `floclab bench api --floor`: a bare FastAPI app with routes of floclab's shapes.

What any FastAPI service on uvicorn pays for a request of the same shape,
with nothing of floclab's: the benchmark runs it beside floclab's server on
the same uvicorn settings (``floclab serve``'s: no access log, the default
log level) and divides floclab's server CPU per request by this app's.

* ``POST /processes/predict/execution``: a pydantic body of the predict's
  shape (``{"inputs": {"physical": {G, D_p, c, rho_p}, "n_f", "t": [...]}}``),
  three numbers computed with numpy (a growth curve at the given times) and
  sent back as JSON; with ``"law": "floclab"`` in the inputs, the engine's
  prediction with floclab's shipped law instead (``floclab.engine.laws.predict``:
  its Gaussian-process surrogate and uncertainty, what floclab's predict
  answers; floclab's predict-floclab scenario asks it inside the law's design,
  dimensionless), returned as a dict for FastAPI to serialise: the same law's
  work with nothing of the service around it;
* ``POST /processes/simulate/execution``: a pydantic body (the scene as a
  dict), one row inserted and committed with the service's durability
  (SQLite in WAL mode, ``synchronous=FULL``, ``BEGIN IMMEDIATE``) on one
  writer thread (the event loop does not wait on the disk), answered 201
  with a ``Location``;
* ``GET /jobs/{job_id}``: one row read by its primary key (an index) on the
  event loop, answered as JSON.

    python -m floclab.service.bench.floor --port P --data-dir DIR
"""

from __future__ import annotations

import argparse
import asyncio
import datetime as dt
import json
import sqlite3
import uuid
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from fastapi import FastAPI, HTTPException
from fastapi.responses import JSONResponse
from pydantic import BaseModel

SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY,
    process TEXT NOT NULL,
    status TEXT NOT NULL,
    inputs TEXT NOT NULL,
    created TEXT NOT NULL,
    updated TEXT NOT NULL
)
"""


class Physical(BaseModel):
    G: float
    D_p: float
    c: float
    rho_p: float


class Dimensionless(BaseModel):
    St: float
    Co: float
    D: float
    phi: float
    rho_s: float


class PredictInputs(BaseModel):
    physical: Physical | None = None
    dimensionless: Dimensionless | None = None
    n_f: float
    t: list[float]
    law: str | None = None


class PredictBody(BaseModel):
    inputs: PredictInputs


class SubmitBody(BaseModel):
    inputs: dict[str, Any]


def _law_prediction(inputs: PredictInputs) -> dict[str, Any]:
    """The engine's prediction of a shipped law (``floclab``), no service around it."""
    from floclab.engine import laws

    if inputs.law != "floclab":
        raise HTTPException(422, "the floor knows the law 'floclab' only")
    return laws.predict(inputs.model_dump(exclude_none=True))


def _connect(path: Path) -> sqlite3.Connection:
    conn = sqlite3.connect(path, isolation_level=None, check_same_thread=False)
    conn.execute("PRAGMA journal_mode=WAL")
    conn.execute("PRAGMA synchronous=FULL")
    conn.execute("PRAGMA busy_timeout=5000")
    return conn


def create_app(data_dir: Path) -> FastAPI:
    data_dir.mkdir(parents=True, exist_ok=True)
    path = data_dir / "floor.sqlite"
    writer = _connect(path)
    writer.execute(SCHEMA)
    reader = _connect(path)
    write_thread = ThreadPoolExecutor(1, thread_name_prefix="floor-writer")
    app = FastAPI(title="floor")

    @app.post("/processes/predict/execution")
    async def predict(body: PredictBody) -> dict[str, Any]:
        if body.inputs.law is not None:
            return _law_prediction(body.inputs)
        p = body.inputs.physical
        if p is None:
            raise HTTPException(422, "physical inputs, or a law")
        t = np.asarray(body.inputs.t)
        # a growth curve towards an equilibrium size: three numbers of numpy
        d_eq = p.D_p * (p.G * p.c / p.rho_p) ** -0.5 * 1e-2 * body.inputs.n_f
        d_f = d_eq - (d_eq - p.D_p) * np.exp(-t / 3600.0)
        return {"D_f_um": (d_f * 1e6).tolist()}

    def _insert(job_id: str, inputs: str, now: str) -> None:
        writer.execute("BEGIN IMMEDIATE")
        try:
            writer.execute(
                "INSERT INTO jobs (id, process, status, inputs, created, updated) "
                "VALUES (?, 'simulate', 'accepted', ?, ?, ?)",
                (job_id, inputs, now, now),
            )
            writer.execute("COMMIT")
        except BaseException:
            writer.execute("ROLLBACK")
            raise

    @app.post("/processes/simulate/execution", status_code=201)
    async def submit(body: SubmitBody) -> JSONResponse:
        job_id = str(uuid.uuid4())
        now = dt.datetime.now(dt.UTC).isoformat()
        await asyncio.get_running_loop().run_in_executor(
            write_thread, _insert, job_id, json.dumps(body.inputs), now
        )
        return JSONResponse(
            {"jobID": job_id, "status": "accepted", "created": now},
            status_code=201,
            headers={"Location": f"/jobs/{job_id}"},
        )

    @app.get("/jobs/{job_id}")
    async def status(job_id: str) -> dict[str, Any]:
        row = reader.execute(
            "SELECT id, process, status, created, updated FROM jobs WHERE id = ?", (job_id,)
        ).fetchone()
        if row is None:
            raise HTTPException(404, "no such job")
        return {
            "jobID": row[0],
            "processID": row[1],
            "status": row[2],
            "created": row[3],
            "updated": row[4],
            "links": [{"href": f"/jobs/{row[0]}", "rel": "self"}],
        }

    return app


def main(argv: list[str] | None = None) -> None:
    import uvicorn

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--data-dir", type=Path, required=True)
    parser.add_argument("--log-level", default="info")
    args = parser.parse_args(argv)
    # floclab serve's uvicorn options (service/cli/main.py _serve)
    uvicorn.run(
        create_app(args.data_dir),
        host="127.0.0.1",
        port=args.port,
        log_level=args.log_level,
        access_log=False,
        timeout_graceful_shutdown=5,
    )


if __name__ == "__main__":
    main()
