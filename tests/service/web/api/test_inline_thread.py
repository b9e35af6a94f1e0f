"""Synchronous executions that read the store run one at a time on the app's inline thread.

predict with a stored law (floclab's: its surrogate, numpy's BLAS threads) is CPU
work; side by side in AnyIO's pool such predictions contended for the cores.
Here concurrent ones must each answer what one alone answers, all on the one
``floclab-inline`` thread, never two at once.
"""

from __future__ import annotations

import asyncio
import threading
import warnings

import httpx

with warnings.catch_warnings():
    warnings.simplefilter("ignore")  # starlette's note about httpx2
    from fastapi.testclient import TestClient

from floclab.service.settings import Settings
from floclab.service.web.api import processes
from floclab.service.web.app import create_app

PATH = "/processes/predict/execution"
INSIDE = {  # floclab's law inside its design: the surrogate answers
    "dimensionless": {"St": 0.1, "Co": 5e-4, "D": 0.1, "phi": 0.02, "rho_s": 2.5},
    "n_f": 2.5,
    "t": [0, 100, 400],
    "law": "floclab",
}


def test_concurrent_predictions_with_a_stored_law_run_one_at_a_time(tmp_path, monkeypatch):
    threads: list[str] = []
    running = [0]
    most = [0]
    lock = threading.Lock()
    run_inline = processes.run_inline

    def watched(*args):
        with lock:
            running[0] += 1
            most[0] = max(most[0], running[0])
            threads.append(threading.current_thread().name)
        try:
            return run_inline(*args)
        finally:
            with lock:
                running[0] -= 1

    monkeypatch.setattr(processes, "run_inline", watched)
    app = create_app(Settings(data_dir=tmp_path / "data", workers=0))
    bodies = [{"inputs": {**INSIDE, "t": [0, 100 + k, 400]}} for k in range(8)]
    with TestClient(app) as client:
        alone = [client.post(PATH, json=b).json() for b in bodies]

        async def together():
            transport = httpx.ASGITransport(app=app)
            async with httpx.AsyncClient(transport=transport, base_url="http://t") as http:
                return await asyncio.gather(*(http.post(PATH, json=b) for b in bodies))

        answers = asyncio.run(together())
    assert [a.status_code for a in answers] == [200] * len(bodies)
    assert [a.json() for a in answers] == alone
    assert alone[0]["answered_by"] == "surrogate"
    assert len(threads) == 2 * len(bodies)
    assert {name.rsplit("_", 1)[0] for name in threads} == {"floclab-inline"}
    assert most[0] == 1
