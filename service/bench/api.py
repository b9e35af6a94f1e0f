"""``floclab bench api``: server CPU per request, throughput and latency of the service.

Measured from outside over HTTP, with a compiled load generator (``wrk``;
the Python clients of earlier versions saturated a core before the server
did, so they measured themselves):

* scenarios: ``predict`` executed synchronously (the paper's law, the
  Strom laboratory case, 101 times), ``predict-readme`` (the README's
  example: three times), ``predict-floclab`` (the same with floclab's law:
  its surrogate's prediction and uncertainty), ``submit`` (a tiny simulate job queued with
  ``Prefer: respond-async``), ``status`` (``GET /jobs/{id}``), ``list``
  (``GET /jobs?limit=10``), ``list-status`` (``?status=failed&limit=10``) and
  ``list-parent`` (``?parent=`` of a 1 500-run sweep, ``limit=10``);
* each at 1, 10 and 50 concurrent connections for ``--duration`` seconds,
  ``--repeat`` times (medians are printed);
* twice: on a fresh database, then with ``--history`` jobs (default
  100 000) bulk-inserted into it; or, with ``--alongside``, once, with a
  second server of the same code whose database holds the ``--history``
  jobs, the runs of the two alternated: the two phases run minutes apart
  under whatever else the machine does, alternated they meet the same load,
  which is what "flat in the job history" has to be measured against.

Each row gives requests/s, p50 and p99 latency (wrk's), the **server CPU
per request** (user + system time of the server's process tree, read from
``/proc`` before and after; less sensitive to other load on the machine
than req/s), the load generator's own CPU per request, and how many cores
the rest of the machine kept busy meanwhile (``other``) and the cores the
hypervisor gave to other guests (``stolen``, /proc/stat's steal), so a
loaded machine, or a shared host, shows.

By default the benchmark starts its own server (``floclab serve --workers
0`` on a free loopback port with a temporary data folder, default log
level): submitted jobs stay queued, so the server's CPU is the API's
alone. ``--web-workers N`` passes that option on. Against a running service
give ``--url``, ``--server-pid`` (for the CPU figures) and
``--database-url`` (for the history phase; otherwise it is skipped).
``--floor`` starts, beside floclab's server and its twin holding
``--history`` jobs, a bare FastAPI app with routes of the same shapes
(:mod:`.floor`: a pydantic predict body and three numbers of numpy back, a
submission committing one row with the service's durability, one indexed
row read) on the same uvicorn settings, alternates the runs of all three
and prints floclab's server CPU per request over the floor's (predict as in
the README, with the paper's law and with floclab's, submission, ``GET
/jobs/{id}``: floclab's fresh server against the floor; the floor's predict
with floclab's law is the engine's own ``laws.predict``, so that ratio is what
the service adds to the law) and the job list's with the history over the fresh store's (the twin
against floclab's fresh server; default scenarios
``predict-readme,predict-floclab,status,list,submit``: the list before the submissions add
jobs to the fresh store).
``--baseline-python PY`` starts a second server with another version's
interpreter (e.g. a virtual environment of the previous release) and
alternates the runs of the two, so that a before/after comparison meets the
same load on a shared machine.

    floclab bench api [--duration 3] [--repeat 3] [--history 100000] [--json]
    floclab bench api --baseline-python ../floclab-main/.venv/bin/python
    floclab bench api --alongside --scenarios status,list,list-parent
    floclab bench api --floor [--concurrency 1]

wrk is Debian's package (``apt-get install -y wrk``); without it the
benchmark says so and stops.

Long module: one benchmark's parts (wrk and its parsing, the server's CPU
from /proc, the bulk history, the servers it starts, the alternated phases,
the floor ratios) measure together and read in the order of a run; none is
used by another command.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import re
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
from floclab.engine.bench import hostspeed
from floclab.service.cli.client import Client, default_token

PREDICT = {"physical": {"G": 35.0, "D_p": 7e-6, "c": 0.05, "rho_p": 2500.0}, "n_f": 2.5, "n_t": 101}
#: the README's example (three times): scenario ``predict-readme``
PREDICT_README = {
    "physical": {"G": 35, "D_p": 7e-6, "c": 0.05, "rho_p": 2500},
    "n_f": 2.5,
    "t": [0, 600, 3600],
}
#: floclab's law inside its design (the paper's case at phi = 0.02, three times), so
#: that its Gaussian-process surrogate answers, with its uncertainty: scenario
#: ``predict-floclab`` (the laboratory's physical inputs lie outside the design)
PREDICT_FLOCLAB = {
    "dimensionless": {"St": 0.1, "Co": 5e-4, "D": 0.1, "phi": 0.02, "rho_s": 2.5},
    "n_f": 2.5,
    "t": [0, 100, 400],
    "law": "floclab",
}
PROBE_SCENE = {"kind": "binary", "t_end": 0.05}
#: runs of the sweep whose children ``list-parent`` pages through
SWEEP_RUNS = 1500
INSTALL_HINT = (
    "floclab bench api needs the 'wrk' load generator (a compiled HTTP benchmark tool):\n"
    "  Debian/Ubuntu:  apt-get install -y wrk\n"
    "  macOS:          brew install wrk\n"
    "then run the benchmark again."
)
CLK_TCK = os.sysconf("SC_CLK_TCK")
DEFAULT_SCENARIOS = "predict,status,list,list-status,list-parent,submit"
#: the list before the submission, which adds jobs to the fresh store
FLOOR_SCENARIOS = "predict-readme,predict-floclab,status,list,submit"
#: with --floor: floclab's scenario -> the floor's of the same shape (the list
#: has none: it is compared with floclab's own fresh store)
FLOOR_PAIRS = {
    "predict-readme": "predict-readme",
    "predict-floclab": "predict-floclab",
    "submit": "submit",
    "status": "status",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--url", help="a running service (default: start one for the benchmark)")
    parser.add_argument("--server-pid", type=int, help="pid of the running service (CPU figures)")
    parser.add_argument(
        "--database-url", help="database of the running service (for the history phase)"
    )
    parser.add_argument("--concurrency", default="1,10,50", help="comma-separated client counts")
    parser.add_argument("--duration", type=int, default=3, help="seconds per measurement")
    parser.add_argument("--repeat", type=int, default=3, help="measurements per row (median)")
    parser.add_argument(
        "--history", type=int, default=100_000, help="jobs stored for the second phase (0: skip)"
    )
    parser.add_argument(
        "--scenarios",
        default=None,
        help="comma-separated subset of the scenarios (default: "
        f"{DEFAULT_SCENARIOS}; with --floor {FLOOR_SCENARIOS})",
    )
    parser.add_argument(
        "--floor",
        action="store_true",
        help="also start a bare FastAPI app of the same route shapes (and floclab's twin "
        "with --history jobs), alternate the runs, print floclab's CPU per request over "
        "the floor's",
    )
    parser.add_argument(
        "--web-workers", type=int, default=None, help="API processes of the started server"
    )
    parser.add_argument(
        "--probes",
        type=int,
        default=5,
        help="with --url: queued jobs timed from submission to a worker's start",
    )
    parser.add_argument(
        "--baseline-python",
        help="also start a server with this interpreter (another version's environment) "
        "and alternate the runs of both, for a before/after under the same load",
    )
    parser.add_argument(
        "--alongside",
        action="store_true",
        help="one phase: each started server beside a twin holding --history jobs, runs "
        "alternated (flatness under the same load)",
    )
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")


# ------------------------------------------------------------------ /proc
def _proc_tree(root: int) -> list[int]:
    """``root`` and all its descendants (pids)."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        children.setdefault(int(fields[1]), []).append(int(entry))
    out, todo = [], [root]
    while todo:
        pid = todo.pop()
        out.append(pid)
        todo.extend(children.get(pid, []))
    return out


def tree_cpu_seconds(root: int) -> float:
    """User + system CPU seconds of ``root``'s process tree (all threads), from /proc."""
    total = 0
    for pid in _proc_tree(root):
        try:
            with open(f"/proc/{pid}/stat") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += int(fields[11]) + int(fields[12])  # utime, stime (fields 14, 15)
    return total / CLK_TCK


def machine_seconds() -> tuple[float, float]:
    """CPU seconds since boot all cores spent busy (not idle, iowait or stolen)
    and the seconds the hypervisor gave to other guests ("steal", /proc/stat).

    Steal is kept apart: on a shared host it is the sign that a figure was
    taken while a neighbour ran, and it is not work of this machine."""
    with open("/proc/stat") as fh:
        values = [int(v) for v in fh.readline().split()[1:]] + [0] * 8
    idle = values[3] + values[4]
    steal = values[7]
    return (sum(values[:8]) - idle - steal) / CLK_TCK, steal / CLK_TCK


# -------------------------------------------------------------------- wrk
_UNITS = {"us": 1e-3, "ms": 1.0, "s": 1e3, "m": 60e3}
_BYTES = {"B": 1, "KB": 1024, "MB": 1024**2, "GB": 1024**3, "TB": 1024**4}


def _ms(text: str) -> float:
    match = re.fullmatch(r"([\d.]+)(us|ms|s|m)", text)
    if not match:
        raise ValueError(f"cannot read wrk's latency {text!r}")
    return float(match.group(1)) * _UNITS[match.group(2)]


def parse_wrk(output: str) -> dict[str, float]:
    """requests, req/s, p50/p99 (ms) and errors from ``wrk --latency`` output."""
    requests = re.search(r"(\d+) requests in [^,]+, ([\d.]+)([KMGT]?B) read", output)
    rate = re.search(r"Requests/sec:\s+([\d.]+)", output)
    if not requests or not rate:
        raise RuntimeError(f"wrk gave no summary:\n{output}")
    pct = dict(re.findall(r"^\s+(50|99)(?:\.000)?%\s+(\S+)", output, flags=re.M))
    bad = re.search(r"Non-2xx or 3xx responses: (\d+)", output)
    sock = re.search(
        r"Socket errors: connect (\d+), read (\d+), write (\d+), timeout (\d+)", output
    )
    return {
        "requests": int(requests.group(1)),
        "requests_per_s": float(rate.group(1)),
        # what the server sent per request (headers included; wrk rounds the total to
        # 3 digits): two servers compared should send the same answer
        "bytes_per_request": float(requests.group(2))
        * _BYTES[requests.group(3)]
        / max(1, int(requests.group(1))),
        "p50_ms": _ms(pct["50"]),
        "p99_ms": _ms(pct["99"]),
        "errors": (int(bad.group(1)) if bad else 0)
        + (sum(int(x) for x in sock.groups()) if sock else 0),
    }


def _lua(method: str, body: Any, headers: dict[str, str]) -> str:
    lines = [f'wrk.method = "{method}"']
    if body is not None:
        lines.append(f"wrk.body = {json.dumps(json.dumps(body))}")
        lines.append('wrk.headers["Content-Type"] = "application/json"')
    lines += [f"wrk.headers[{json.dumps(k)}] = {json.dumps(v)}" for k, v in headers.items()]
    return "\n".join(lines) + "\n"


@dataclass
class Scenario:
    name: str
    method: str
    path: str
    body: Any = None
    headers: dict[str, str] | None = None


def run_wrk(
    url: str, scenario: Scenario, clients: int, duration: float, workdir: Path
) -> dict[str, float]:
    script = workdir / f"{scenario.name}.lua"
    script.write_text(_lua(scenario.method, scenario.body, scenario.headers or {}))
    threads = 1 if clients < 10 else 2
    command = [
        "wrk",
        f"-t{threads}",
        f"-c{clients}",
        f"-d{max(1, round(duration))}s",
        "--latency",
        "--timeout",
        "30s",
        "-s",
        str(script),
        url.rstrip("/") + scenario.path,
    ]
    done = subprocess.run(command, capture_output=True, text=True, timeout=duration + 60)
    if done.returncode != 0:
        raise RuntimeError(f"wrk failed ({done.returncode}): {done.stderr or done.stdout}")
    return parse_wrk(done.stdout)


def wait_quiet(server_pid: int | None, timeout: float = 120.0) -> None:
    """Until the server uses under 5 % of a core: requests that wrk abandoned at the end
    of a slow run are still being served, and would be charged to the next run."""
    if not server_pid:
        return
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        before = tree_cpu_seconds(server_pid)
        time.sleep(0.25)
        if tree_cpu_seconds(server_pid) - before < 0.05 * 0.25 + 1.0 / CLK_TCK:
            return


def measure(
    url: str, scenario: Scenario, clients: int, duration: float, server_pid: int | None, workdir
) -> dict[str, Any]:
    """One wrk run with the server's, the client's and the machine's CPU around it.

    A run that completes fewer than 50 requests is made again, longer (up to
    30 s), so that every figure rests on enough requests."""
    wait_quiet(server_pid)
    before_server = tree_cpu_seconds(server_pid) if server_pid else 0.0
    before_client = os.times()
    before_machine, before_steal = machine_seconds()
    wall0 = time.monotonic()
    figures = run_wrk(url, scenario, clients, duration, workdir)
    wall = time.monotonic() - wall0
    after_client = os.times()
    after_machine, after_steal = machine_seconds()
    machine = after_machine - before_machine
    server = (tree_cpu_seconds(server_pid) - before_server) if server_pid else float("nan")
    client = (after_client.children_user - before_client.children_user) + (
        after_client.children_system - before_client.children_system
    )
    n = max(1, figures["requests"])
    if n < 50 and duration < 30:
        return measure(url, scenario, clients, min(30, 4 * duration), server_pid, workdir)
    if figures["errors"]:
        raise RuntimeError(
            f"{scenario.name} at {clients} clients: {figures['errors']} failed requests"
        )
    return {
        **figures,
        "clients": clients,
        "server_cpu_ms": 1000 * server / n,
        "client_cpu_ms": 1000 * client / n,
        "server_cores": server / wall,
        "other_cores": max(0.0, (machine - client - (server if server_pid else 0.0)) / wall),
        "stolen_cores": (after_steal - before_steal) / wall,
    }


def _median_row(samples: list[dict[str, Any]]) -> dict[str, Any]:
    keys = [
        "requests_per_s",
        "p50_ms",
        "p99_ms",
        "server_cpu_ms",
        "client_cpu_ms",
        "server_cores",
        "other_cores",
        "stolen_cores",
        "bytes_per_request",
    ]
    row = {k: statistics.median(s[k] for s in samples) for k in keys}
    row["clients"] = samples[0]["clients"]
    row["requests"] = sum(s["requests"] for s in samples)
    row["repeats"] = len(samples)
    return row


# ---------------------------------------------------------------- history
def fill_history(
    database_url: str, n: int, *, sweep_runs: int = 0, older: bool = False
) -> str | None:
    """Insert ``n`` finished jobs (older than any live one) in one transaction.

    A minute apart from 400 days ago on; ``older``: ending there instead, so
    that they lie behind what an earlier call filled (the history behind the
    service's latest work: a twin's newest jobs are then its sibling's).

    The rows look like a working service's: mostly successful simulate jobs
    with inputs and a summary output, some failed, a few fit-law and sweep
    parents; with ``sweep_runs`` one sweep parent and that many children
    are among them. Returns the sweep parent's id (None without one).
    Uses executemany inside one BEGIN IMMEDIATE (its time for 100 000:
    docs/service-internals.md, "Figures behind the code's comments").
    """
    from floclab.service.store import db
    from sqlalchemy import insert

    engine = db.make_engine(database_url)
    start = dt.datetime.now(dt.UTC) - dt.timedelta(days=400)
    if older:
        start -= dt.timedelta(seconds=60 * (n + 1))
    parent_id = str(uuid.uuid4()) if sweep_runs else None
    rows: list[dict[str, Any]] = []

    def row(i: int, process: str, status: str, parent: str | None) -> dict[str, Any]:
        created = start + dt.timedelta(seconds=60 * i)
        jid = str(uuid.uuid4())
        return {
            "id": jid,
            "process": process,
            "status": status,
            "inputs": {"kind": "binary", "t_end": 0.05, "seed": i},
            "outputs": {"summary": {"N_f": [1.0, 2.0, 3.5], "D_f": 12.5, "steps": 1000 + i}}
            if status == "successful"
            else None,
            "message": "finished" if status == "successful" else "simulation failed: NaN",
            "progress": 100.0,
            "parent_id": parent,
            "idempotency_key": None,
            "request_hash": "0" * 64,
            "attempts": 1,
            "max_attempts": 3,
            "worker_id": "bench:0",
            "lease_expires": None,
            "created": created,
            "started": created,
            "finished": created + dt.timedelta(seconds=5),
            "updated": created + dt.timedelta(seconds=5),
        }

    plain = n - (sweep_runs + 1 if sweep_runs else 0)
    for i in range(max(0, plain)):
        process = "fit-law" if i % 97 == 0 else "sweep" if i % 101 == 0 else "simulate"
        rows.append(row(i, process, "failed" if i % 13 == 0 else "successful", None))
    if parent_id is not None:
        base = max(0, plain)
        parent = row(base, "sweep", "successful", None)
        parent["id"] = parent_id
        rows.append(parent)
        for k in range(sweep_runs):
            rows.append(row(base + 1 + k, "simulate", "successful", parent_id))
    try:
        with db.writer(engine).begin() as conn:
            if rows:
                conn.execute(insert(db.Job), rows)
    finally:
        engine.dispose()
    return parent_id


# ------------------------------------------------------------ queue start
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


def queue_start(url: str, probes: int) -> dict[str, Any] | None:
    """Median seconds from submission to a worker's start, with idle workers (None: none)."""
    with Client(url) as client:
        if not client.health()["workers"]["alive"] or probes <= 0:
            return None
        _wait_idle(client)
        _probe(client)  # a first job may pay for numba loading in a fresh worker
        samples = [_probe(client) for _ in range(probes)]
    server = [x["server_s"] for x in samples]
    return {
        "probes": probes,
        "median_ms": 1000 * statistics.median(server),
        "max_ms": 1000 * max(server),
        "client_median_ms": 1000 * statistics.median(x["client_s"] for x in samples),
    }


# ----------------------------------------------------------------- server
def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class Server:
    """``floclab serve --workers 0`` on a free port with a temporary data folder.

    ``python``: the interpreter to run it with (another version's virtual
    environment, for ``--baseline-python``)."""

    def __init__(
        self,
        workdir: Path,
        web_workers: int | None = None,
        python: str | None = None,
        floor: bool = False,
    ):
        workdir.mkdir(parents=True, exist_ok=True)
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.data_dir = workdir / "data"
        self.database_url = None if floor else f"sqlite:///{self.data_dir / 'floclab.sqlite'}"
        module = "floclab.service.bench.floor" if floor else "floclab.service.cli.main"
        command = [python or sys.executable, "-m", module]
        if not floor:
            command += ["serve", "--workers", "0"]
        command += ["--port", str(self.port), "--data-dir", str(self.data_dir)]
        if web_workers is not None and not floor:
            command += ["--web-workers", str(web_workers)]
        env = {k: v for k, v in os.environ.items() if not k.startswith("FLOCLAB_")}
        self.data_dir.mkdir(parents=True, exist_ok=True)  # serve refuses a missing data folder
        self.log = open(workdir / "server.log", "wb")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            command, stdout=self.log, stderr=subprocess.STDOUT, env=env, cwd=workdir
        )

    def wait_ready(self, timeout: float = 120) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"the server exited ({self.proc.returncode}); see its log")
            try:
                if httpx.get(self.url + "/openapi.json", timeout=2).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise TimeoutError("the server did not answer in time")

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.log.close()


# -------------------------------------------------------------------- run
def _scenarios(job_id: str, sweep_id: str | None, token: str | None) -> dict[str, Scenario]:
    auth = {"Authorization": f"Bearer {token}"} if token else {}
    out = {
        "predict": Scenario(
            "predict", "POST", "/processes/predict/execution", {"inputs": PREDICT}, auth
        ),
        "predict-readme": Scenario(
            "predict-readme",
            "POST",
            "/processes/predict/execution",
            {"inputs": PREDICT_README},
            auth,
        ),
        "predict-floclab": Scenario(
            "predict-floclab",
            "POST",
            "/processes/predict/execution",
            {"inputs": PREDICT_FLOCLAB},
            auth,
        ),
        "status": Scenario("status", "GET", f"/jobs/{job_id}"),
        "list": Scenario("list", "GET", "/jobs?limit=10"),
        "list-status": Scenario("list-status", "GET", "/jobs?status=failed&limit=10"),
        "submit": Scenario(
            "submit",
            "POST",
            "/processes/simulate/execution",
            {"inputs": PROBE_SCENE},
            {**auth, "Prefer": "respond-async"},
        ),
    }
    if sweep_id is not None:
        out["list-parent"] = Scenario("list-parent", "GET", f"/jobs?parent={sweep_id}&limit=10")
    return out


@dataclass
class Target:
    """A server under test: its name in the output, URL, pid, database and scenarios."""

    name: str
    url: str
    pid: int | None
    database_url: str | None
    job_id: str = ""
    sweep_id: str | None = None
    floor: bool = False


def _phase(
    targets: list[Target],
    names: list[str],
    levels: list[int],
    args,
    token,
    workdir,
    log,
) -> list[dict[str, Any]]:
    """Every scenario at every level; with several targets their runs alternate,
    so that they meet the same load on the machine."""
    rows = []
    for name in names:
        for clients in levels:
            wanted = _targets_for(name, targets)
            found = {t.name: _scenarios(t.job_id, t.sweep_id, token).get(name) for t in wanted}
            plans = {k: v for k, v in found.items() if v is not None}
            if not plans or len(plans) < len(wanted):
                continue
            targets_here = [t for t in targets if t.name in plans]
            samples: dict[str, list[dict[str, Any]]] = {t.name: [] for t in targets_here}
            for target in targets_here:  # warm-up
                run_wrk(target.url, plans[target.name], clients, 1, workdir)
            for _ in range(max(1, args.repeat)):
                for target in targets_here:
                    for other in targets:  # the other server may still serve abandoned requests
                        wait_quiet(other.pid)
                    samples[target.name].append(
                        measure(
                            target.url,
                            plans[target.name],
                            clients,
                            args.duration,
                            target.pid,
                            workdir,
                        )
                    )
            level_rows = []
            for target in targets_here:
                row = {"scenario": name, "server": target.name, **_median_row(samples[target.name])}
                level_rows.append(row)
                log(_format_row(row, len(targets) > 1))
            for warning in unlike_answers(level_rows):
                log(f"-- {name} at {clients}: {warning}")
            rows += level_rows
    return rows


def _targets_for(name: str, targets: list[Target]) -> list[Target]:
    """The targets a scenario runs on: all of them, except with a floor
    (``--floor``): a scenario the floor has is run on the floor and the
    servers without a history (the history twins add nothing to it), the
    others (the job lists) on floclab's servers and their twins only."""
    if not any(t.floor for t in targets):
        return targets
    if name in FLOOR_PAIRS:
        return [t for t in targets if t.floor or "+" not in t.name]
    return [t for t in targets if not t.floor]


def unlike_answers(rows: list[dict[str, Any]], tolerance: float = 0.05) -> list[str]:
    """Servers of the same code (a name and its ``+history`` twin) whose answers
    differ in size by more than ``tolerance``: their CPU figures do not compare
    the same work (a list of one job against a page of ten)."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault(row["server"].split("+")[0], []).append(row)
    out = []
    for group in groups.values():
        sizes = [r["bytes_per_request"] for r in group]
        if len(group) > 1 and max(sizes) > (1 + tolerance) * min(sizes):
            shown = ", ".join(f"{r['server']} {r['bytes_per_request']:.0f} B" for r in group)
            out.append(f"answers of different sizes ({shown}): not like for like")
    return out


def _prepare(target: Target, token: str | None, with_sweep: bool) -> None:
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    with httpx.Client(base_url=target.url, headers=headers, timeout=30) as http:
        job = http.post(
            "/processes/simulate/execution",
            json={"inputs": PROBE_SCENE},
            headers={"Prefer": "respond-async"},
        )
        job.raise_for_status()
        target.job_id = job.json()["jobID"]
    if target.database_url and with_sweep and not target.floor:
        target.sweep_id = fill_history(target.database_url, SWEEP_RUNS + 1, sweep_runs=SWEEP_RUNS)


def run(args: argparse.Namespace, log=print) -> dict[str, Any]:
    if shutil.which("wrk") is None:
        raise SystemExit(INSTALL_HINT)
    levels = [int(x) for x in str(args.concurrency).split(",") if x.strip()]
    floor = bool(getattr(args, "floor", False))
    chosen = args.scenarios or (FLOOR_SCENARIOS if floor else DEFAULT_SCENARIOS)
    names = [x.strip() for x in str(chosen).split(",") if x.strip()]
    token = default_token() if args.url else None
    workdir = Path(tempfile.mkdtemp(prefix="floclab-bench-api-"))
    servers: list[Server] = []
    try:
        targets: list[Target] = []
        alongside = (args.alongside or floor) and args.history > 0
        if args.url:
            if alongside or floor:
                raise SystemExit("--alongside and --floor start their own servers: leave out --url")
            targets.append(Target("this", args.url, args.server_pid, args.database_url))
        else:
            versions = [("baseline", args.baseline_python)] if args.baseline_python else []
            versions.append(("this", None))
            names_of = []
            for name, python in versions:
                servers.append(Server(workdir / name, args.web_workers, python))
                names_of.append(name)
                if alongside:
                    twin = f"{name}+{args.history}"
                    servers.append(Server(workdir / twin, args.web_workers, python))
                    names_of.append(twin)
            if floor:
                servers.append(Server(workdir / "floor", floor=True))
                names_of.append("floor")
            for server in servers:
                server.wait_ready()
            targets = [
                Target(n, s.url, s.proc.pid, s.database_url, floor=n == "floor")
                for n, s in zip(names_of, servers)
            ]
        for target in targets:
            # the benchmark's own databases always hold the sweep, so that each
            # list answers a full page on both the fresh one and its twin (a list
            # of the one live job is cheaper for that reason alone); a running
            # service gets the sweep only when list-parent asks for it
            _prepare(target, token, "list-parent" in names or not args.url)
        if alongside:
            for target in [t for t in targets if not t.floor][1::2]:
                fill_history(target.database_url, args.history, older=True)  # type: ignore[arg-type]
        out: dict[str, Any] = {
            "targets": [{"name": t.name, "url": t.url, "pid": t.pid} for t in targets],
            "baseline_python": args.baseline_python,
            "cores": os.cpu_count(),
            "loadavg_start": open("/proc/loadavg").read().split()[:3],
            "probe_ms_start": hostspeed.probe_ms(),
            "duration_s": args.duration,
            "repeat": args.repeat,
            "phases": [],
        }
        log(_header(len(targets) > 1))
        fresh = f"1 job, one {SWEEP_RUNS}-run sweep; submit adds its jobs"
        if alongside:
            log(
                f"-- fresh databases ({fresh}) alongside their twins with {args.history} "
                "more jobs, runs alternated"
            )
            history: str | int = f"fresh and {args.history} alongside"
        else:
            log(f"-- fresh database ({fresh})")
            history = "fresh"
        rows = _phase(targets, names, levels, args, token, workdir, log)
        out["phases"].append({"history": history, "rows": rows})
        if floor:
            out["floor_ratios"] = floor_ratios(rows, args.history if alongside else 0)
            log(format_floor_ratios(out["floor_ratios"]))
        if not alongside and args.history > 0:
            if all(t.database_url for t in targets):
                for target in targets:
                    t0 = time.monotonic()
                    fill_history(target.database_url, args.history, older=True)  # type: ignore[arg-type]
                    took = time.monotonic() - t0
                    log(
                        f"-- {target.name}: {args.history} more jobs stored (bulk insert {took:.1f} s)"
                    )
                rows = _phase(targets, names, levels, args, token, workdir, log)
                out["phases"].append({"history": args.history, "rows": rows})
            else:
                log("-- history phase skipped: give --database-url of the running service")
        out["queue_start"] = queue_start(targets[-1].url, args.probes) if args.url else None
        if out["queue_start"]:
            q = out["queue_start"]
            log(
                f"queue start (submission -> worker start, idle workers, {q['probes']} jobs): "
                f"median {q['median_ms']:.0f} ms, max {q['max_ms']:.0f} ms "
                f"(seen by the client after {q['client_median_ms']:.0f} ms)"
            )
        out["loadavg_end"] = open("/proc/loadavg").read().split()[:3]
        out["probe_ms_end"] = hostspeed.probe_ms()
        return out
    finally:
        for server in servers:
            server.stop()
        shutil.rmtree(workdir, ignore_errors=True)


def floor_ratios(rows: list[dict[str, Any]], history: int) -> list[dict[str, Any]]:
    """floclab's server CPU per request over the floor's, per scenario and
    clients; and the job list with ``history`` jobs over the fresh store's."""
    by = {(r["scenario"], r["server"], r["clients"]): r for r in rows}
    out = []
    for (scenario, server, clients), row in by.items():
        if server != "this":
            continue
        against = None
        if scenario in FLOOR_PAIRS:
            against = by.get((FLOOR_PAIRS[scenario], "floor", clients))
            what = "floor"
        elif history:
            against = by.get((scenario, f"this+{history}", clients))
            what = f"this+{history}"
        if against is None:
            continue
        if what == "floor":
            ratio = row["server_cpu_ms"] / against["server_cpu_ms"]
        else:  # the list with the history over the fresh store
            ratio = against["server_cpu_ms"] / row["server_cpu_ms"]
        out.append(
            {
                "scenario": scenario,
                "clients": clients,
                "against": what,
                "this_ms": row["server_cpu_ms"],
                "other_ms": against["server_cpu_ms"],
                "ratio": ratio,
            }
        )
    return out


def format_floor_ratios(ratios: list[dict[str, Any]]) -> str:
    lines = [
        "server CPU per request: floclab over the bare FastAPI floor (same uvicorn, same run, "
        "alternated); the list: with the history over the fresh store",
        f"{'scenario':15} {'clients':>7} {'floclab ms':>10} {'against':>12} {'its ms':>8} "
        f"{'ratio':>6}",
    ]
    for r in ratios:
        lines.append(
            f"{r['scenario']:15} {r['clients']:7d} {r['this_ms']:10.3f} {r['against']:>12} "
            f"{r['other_ms']:8.3f} {r['ratio']:6.2f}"
        )
    return "\n".join(lines)


def _header(named: bool = False) -> str:
    return (f"{'server':15} " if named else "") + (
        f"{'scenario':12} {'clients':>7} {'req/s':>8} {'p50 ms':>8} {'p99 ms':>8} "
        f"{'server CPU ms/req':>17} {'client ms/req':>13} {'server cores':>12} "
        f"{'other cores':>11} {'stolen':>6}"
    )


def _format_row(row: dict[str, Any], named: bool = False) -> str:
    return (f"{row['server']:15} " if named else "") + (
        f"{row['scenario']:12} {row['clients']:7d} {row['requests_per_s']:8.0f} "
        f"{row['p50_ms']:8.2f} {row['p99_ms']:8.2f} {row['server_cpu_ms']:17.3f} "
        f"{row['client_cpu_ms']:13.3f} {row['server_cores']:12.2f} {row['other_cores']:11.2f} "
        f"{row['stolen_cores']:6.2f}"
    )


def main(args: argparse.Namespace) -> int:
    # a SIGTERM stops the servers this benchmark started, as Ctrl-C does
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    quiet = args.json
    figures = run(args, log=(lambda *_: None) if quiet else print)
    if quiet:
        print(json.dumps(figures, indent=2))
        return 0
    print(
        f"{figures['cores']} cores; load average {' '.join(figures['loadavg_start'])} at start, "
        f"{' '.join(figures['loadavg_end'])} at the end; medians of {figures['repeat']} runs "
        f"of {figures['duration_s']:g} s"
    )
    print(hostspeed.describe(figures["probe_ms_start"], figures["probe_ms_end"]))
    return 0
