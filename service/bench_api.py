"""``floclab bench api``: throughput and latency of a running service.

Two figures, measured from outside over HTTP:

* ``predict`` executed synchronously (the paper's law for the Strom
  laboratory case) by 1, 10 and 50 concurrent clients: requests per second
  and p50/p99 latency. Each level sends ``--requests`` requests after a short
  warm-up; every answer must be 200.
* queue start time: a tiny simulate job (the two-particle scene, t_end 0.05)
  is submitted with ``Prefer: respond-async`` while the workers are idle,
  and the time from its ``created`` to its ``started`` stamp (both set by
  the service) is recorded, ``--probes`` times. The client-side time until
  the first poll that sees it running is reported too.

    floclab bench api --url http://127.0.0.1:8000 [--json]
"""

from __future__ import annotations

import argparse
import asyncio
import datetime as dt
import json
import statistics
import time

import httpx

from .client import Client, default_token, default_url

PREDICT = {"physical": {"G": 35.0, "D_p": 7e-6, "c": 0.05, "rho_p": 2500.0}, "n_f": 2.5, "n_t": 101}
PROBE_SCENE = {"kind": "binary", "t_end": 0.05}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--url", default=default_url(), help="service URL (default $FLOCLAB_URL or %(default)s)"
    )
    parser.add_argument("--concurrency", default="1,10,50", help="comma-separated client counts")
    parser.add_argument(
        "--requests", type=int, default=400, help="predict requests per concurrency level"
    )
    parser.add_argument(
        "--probes", type=int, default=5, help="queued jobs timed from submission to start"
    )
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")


def _percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    index = min(len(ordered) - 1, max(0, int(round(q / 100 * (len(ordered) - 1)))))
    return ordered[index]


async def _predict_level(url: str, headers: dict, clients: int, total: int) -> dict:
    latencies: list[float] = []
    remaining = total
    body = {"inputs": PREDICT}
    limits = httpx.Limits(max_connections=clients, max_keepalive_connections=clients)
    async with httpx.AsyncClient(base_url=url, headers=headers, limits=limits, timeout=60) as http:

        async def one() -> float:
            start = time.perf_counter()
            response = await http.post("/processes/predict/execution", json=body)
            if response.status_code != 200:
                raise RuntimeError(
                    f"predict answered {response.status_code}: {response.text[:300]}"
                )
            return time.perf_counter() - start

        async def client() -> None:
            nonlocal remaining
            while remaining > 0:
                remaining -= 1
                latencies.append(await one())

        await asyncio.gather(*(one() for _ in range(min(clients, 10))))  # warm connections
        start = time.perf_counter()
        await asyncio.gather(*(client() for _ in range(clients)))
        wall = time.perf_counter() - start
    return {
        "clients": clients,
        "requests": len(latencies),
        "requests_per_s": len(latencies) / wall,
        "p50_ms": 1000 * _percentile(latencies, 50),
        "p99_ms": 1000 * _percentile(latencies, 99),
    }


def _stamp(text: str) -> dt.datetime:
    return dt.datetime.fromisoformat(text.replace("Z", "+00:00"))


def _probe(client: Client, timeout: float = 300) -> dict:
    """Submit one tiny job to idle workers; seconds from created to started."""
    t0 = time.perf_counter()
    job = client.submit("simulate", PROBE_SCENE)
    deadline = time.monotonic() + timeout
    while True:
        info = client.job(job["jobID"])
        if info["status"] != "accepted":
            break
        if time.monotonic() > deadline:
            raise TimeoutError(
                f"job {job['jobID']} not started after {timeout} s (no idle worker?)"
            )
        time.sleep(0.005)
    seen = time.perf_counter() - t0
    client.wait(job["jobID"], timeout=timeout, poll=0.05)
    return {
        "server_s": (_stamp(info["started"]) - _stamp(info["created"])).total_seconds(),
        "client_s": seen,
    }


def _wait_idle(client: Client, timeout: float = 300) -> None:
    deadline = time.monotonic() + timeout
    while (
        client.jobs(status="running", limit=1)["numberMatched"]
        or client.jobs(status="accepted", limit=1)["numberMatched"]
    ):
        if time.monotonic() > deadline:
            raise TimeoutError(
                "the service's queue did not drain; the start-time probe needs idle workers"
            )
        time.sleep(0.2)


def run(url: str, levels: list[int], requests: int, probes: int) -> dict:
    token = default_token()
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    out: dict = {"url": url, "predict": [], "queue_start": None}
    for clients in levels:
        out["predict"].append(
            asyncio.run(_predict_level(url, headers, clients, max(requests, clients)))
        )
    with Client(url) as client:
        if client.health()["workers"]["alive"] and probes > 0:
            _wait_idle(client)
            _probe(client)  # a first job may pay for numba loading in a fresh worker
            samples = [_probe(client) for _ in range(probes)]
            server = [s["server_s"] for s in samples]
            out["queue_start"] = {
                "probes": probes,
                "median_ms": 1000 * statistics.median(server),
                "max_ms": 1000 * max(server),
                "client_median_ms": 1000 * statistics.median(s["client_s"] for s in samples),
            }
    return out


def main(args: argparse.Namespace) -> int:
    levels = [int(x) for x in str(args.concurrency).split(",") if x.strip()]
    figures = run(args.url, levels, args.requests, args.probes)
    if args.json:
        print(json.dumps(figures, indent=2))
        return 0
    print(f"floclab bench api  {figures['url']}")
    print(f"predict (sync, paper law, {args.requests} requests per level)")
    print(f"  {'clients':>7}  {'req/s':>8}  {'p50 ms':>8}  {'p99 ms':>8}")
    for row in figures["predict"]:
        print(
            f"  {row['clients']:7d}  {row['requests_per_s']:8.1f}  {row['p50_ms']:8.2f}  {row['p99_ms']:8.2f}"
        )
    start = figures["queue_start"]
    if start is None:
        print("queue start: skipped (no live workers)")
    else:
        print(
            f"queue start (submission -> worker start, idle workers, {start['probes']} jobs): "
            f"median {start['median_ms']:.0f} ms, max {start['max_ms']:.0f} ms "
            f"(seen by the client after {start['client_median_ms']:.0f} ms)"
        )
    return 0
