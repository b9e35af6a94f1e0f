"""The ``floclab`` command.

Local commands come from the engine (``run``; ``analyze``, ``predict``,
``calibrate``), each module registering its own sub-commands; the service
adds ``serve`` and the commands that talk to a running service over HTTP
(``submit``, ``status``, ``sweep``, ``dismiss``), plus ``bench engine|laws|api``.
The remote commands take ``--url`` (default ``$FLOCLAB_URL`` or
http://127.0.0.1:8000) and send ``$FLOCLAB_API_TOKEN`` as the bearer token.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path
from typing import Any

#: modules that add sub-commands with ``register(subparsers)``
REGISTRARS = (
    "floclab.engine.cli.run",
    "floclab.engine.cli.analysis",
    "floclab.engine.cli.validate",
    "floclab.service.cli.campaign",
    "floclab.service.cli.backup",
)
#: ``floclab bench <name>``: module with ``add_arguments(parser)`` and ``main(args)``
BENCHES = {
    "engine": ("floclab.engine.bench.engine", "engine speed: particle-steps/s, one paper run"),
    "laws": ("floclab.engine.bench.laws", "law evaluation and calibration wall times"),
    "calls": (
        "floclab.engine.bench.calls",
        "per-call costs behind the kernels' comments: a scalar test, sin/cos, a kernel call",
    ),
    "validate": (
        "floclab.engine.bench.validation",
        "floclab validate over every shipped laboratory series: wall and CPU time",
    ),
    "accuracy": ("floclab.engine.bench.accuracy", "work-precision study: cost against error"),
    "stability": ("floclab.engine.bench.stability", "hard cases at the defaults: finite, bounded"),
    "levers": (
        "floclab.engine.bench.levers",
        "what early stop, a T_c ceiling by region and a state-chosen dt save on runs made",
    ),
    "capped": (
        "floclab.engine.bench.capped",
        "a capped run's equilibrium estimate: candidates against runs re-run far past the cap",
    ),
    "api": (
        "floclab.service.bench.api",
        "server CPU per request, req/s and latency of the API under wrk (empty and 100 000 jobs)",
    ),
    "flatness": (
        "floclab.service.bench.flatness",
        "the API's reads in process: CPU per request with a small and a 100 000-job history",
    ),
    "dask": (
        "floclab.service.bench.executors",
        "sweep throughput and overheads: Dask against local",
    ),
}


# ------------------------------------------------------------------ serve
def serve_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The settings ``floclab serve``'s flags set (the rest come from FLOCLAB_*)."""
    values = {
        "host": args.host,
        "port": args.port,
        "workers": args.workers,
        "data_dir": args.data_dir,
        "database_url": args.database_url,
        "executor": args.executor,
        "dask_scheduler": args.scheduler,
    }
    if args.scheduler and not args.executor:  # a scheduler address means Dask
        values["executor"] = "dask"
    return {key: value for key, value in values.items() if value is not None}


def _serve(args: argparse.Namespace) -> int:
    import uvicorn
    from floclab.service.settings import Settings
    from floclab.service.store import preflight
    from floclab.service.web.app import create_app

    settings = Settings(**serve_overrides(args))
    preflight.check(settings)  # a missing or read-only folder, a damaged database: one line
    # No access log unless asked for: a log record per request costs more CPU
    # than a small request itself.
    options = {
        "log_level": args.log_level,
        "access_log": args.access_log,
        "timeout_graceful_shutdown": 5,
    }
    if args.web_workers > 1:
        from floclab.service.web.multiprocess import serve

        serve(settings, args.web_workers, **options)
        return 0
    uvicorn.run(create_app(settings), host=settings.host, port=settings.port, **options)
    return 0


def _warm_up(args: argparse.Namespace) -> int:
    from floclab.service.executors.local import warm_up
    from floclab.service.settings import Settings

    spec = Settings().warmup
    seconds = warm_up(spec)
    print(f"engine compiled in {seconds or 0.0:.1f} s ({spec or 'no warm-up'})")
    return 0


# ----------------------------------------------------------------- remote
def _client(args: argparse.Namespace):
    from floclab.service.cli.client import Client

    return Client(args.url)


def _print(doc: Any) -> None:
    print(json.dumps(doc, indent=2))


def _read_json(path: str) -> dict:
    try:
        return json.loads(Path(path).read_text() if path != "-" else sys.stdin.read())
    except (OSError, json.JSONDecodeError) as exc:
        raise SystemExit(f"floclab: cannot read {path}: {exc}") from None


def _follow(client, info: dict, args) -> int:
    """Print the job's progress on stderr until it ends; exit status 0 if successful."""
    if not args.wait:
        _print(info)
        return 0

    tty = sys.stderr.isatty()
    last = None

    def show(update: dict) -> None:
        nonlocal last
        line = f"{update['status']:>10} {update['progress']:3d} %  {update.get('message') or ''}"[
            :79
        ]
        if line != last:  # on a terminal one line redrawn in place, else one line per change
            print(
                f"\r{line:79}" if tty else line,
                end="" if tty else "\n",
                file=sys.stderr,
                flush=True,
            )
            last = line

    final = client.wait(info["jobID"], timeout=args.timeout, on_update=show)
    if tty:
        print(file=sys.stderr)
    _print(final)
    return 0 if final["status"] == "successful" else 1


def _submit_inputs(doc: dict) -> dict:
    """A file holds the process inputs (for simulate: the scene), or a whole
    execute request ``{"inputs": {...}}``."""
    if set(doc) <= {"inputs", "outputs", "response", "subscriber"} and "inputs" in doc:
        return doc["inputs"]
    return doc


def _submit(args: argparse.Namespace) -> int:
    with _client(args) as client:
        inputs = _submit_inputs(_read_json(args.file))
        info = client.submit(args.process, inputs, idempotency_key=args.idempotency_key)
        return _follow(client, info, args)


def _sweep(args: argparse.Namespace) -> int:
    args.process = "sweep"
    return _submit(args)


def _status(args: argparse.Namespace) -> int:
    with _client(args) as client:
        if args.job:
            _print(client.results(args.job) if args.results else client.job(args.job))
            return 0
        page = client.jobs(
            status=args.status, process=args.process, limit=args.limit, offset=args.offset
        )
        if args.json:
            _print(page)
            return 0
        print(f"{'job':36}  {'process':9}  {'status':10}  {'%':>3}  message")
        for job in page["jobs"]:
            print(
                f"{job['jobID']:36}  {job['processID']:9}  {job['status']:10}  {job['progress']:3d}  "
                f"{job.get('message') or ''}"
            )
        print(f"({page['numberReturned']} of {page['numberMatched']} jobs)", file=sys.stderr)
        return 0


def _dismiss(args: argparse.Namespace) -> int:
    with _client(args) as client:
        _print(client.dismiss(args.job))
        return 0


def _remote(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    from floclab.service.cli.client import default_url

    parser.add_argument(
        "--url", default=default_url(), help="service URL (default $FLOCLAB_URL or %(default)s)"
    )
    return parser


def _add_wait(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--wait", action="store_true", help="follow the job until it ends")
    parser.add_argument(
        "--timeout", type=float, default=3600, help="give up waiting after this many seconds"
    )
    parser.add_argument(
        "--idempotency-key", help="resubmitting with the same key returns the same job"
    )


# ------------------------------------------------------------------ bench
def _bench(args: argparse.Namespace) -> int:
    module = importlib.import_module(BENCHES[args.bench][0])
    return module.main(args) or 0


def _add_bench(sub) -> None:
    bench = sub.add_parser("bench", help="benchmarks (engine, laws, api)")
    which = bench.add_subparsers(dest="bench", required=True, metavar="{" + ",".join(BENCHES) + "}")
    for name, (module_name, help_text) in BENCHES.items():
        parser = which.add_parser(name, help=help_text)
        importlib.import_module(module_name).add_arguments(parser)
        parser.set_defaults(func=_bench)


# ----------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="floclab",
        description="Cohesive-sediment flocculation: engine, analysis and job service.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in REGISTRARS:
        importlib.import_module(name).register(sub)
    from floclab.service.cli.client import remote_predict

    sub.choices["predict"].set_defaults(remote_predict=remote_predict)  # the only HTTP client

    serve = sub.add_parser("serve", help="start the service (API and local workers)")
    serve.add_argument("--host", help="bind address (default 127.0.0.1, $FLOCLAB_HOST)")
    serve.add_argument("--port", type=int, help="port (default 8000, $FLOCLAB_PORT)")
    serve.add_argument(
        "--workers", type=int, help="local worker processes (default: cores, $FLOCLAB_WORKERS)"
    )
    serve.add_argument(
        "--data-dir", type=Path, help="data folder (default ./floclab-data, $FLOCLAB_DATA_DIR)"
    )
    serve.add_argument("--database-url", help="SQLAlchemy URL (default SQLite in the data folder)")
    serve.add_argument(
        "--executor",
        choices=["local", "dask"],
        help="who runs the jobs: local worker processes (default) or Dask ($FLOCLAB_EXECUTOR)",
    )
    serve.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="Dask scheduler, e.g. tcp://head:8786 (implies --executor dask; without it "
        "Dask starts a LocalCluster of --workers processes; $FLOCLAB_DASK_SCHEDULER)",
    )
    serve.add_argument(
        "--log-level", default="info", choices=["critical", "error", "warning", "info", "debug"]
    )
    serve.add_argument(
        "--access-log", action="store_true", help="log every request (off by default: CPU)"
    )
    serve.add_argument(
        "--web-workers",
        type=int,
        default=1,
        metavar="N",
        help="API processes (default 1); the job workers keep one supervisor (docs/service-internals.md)",
    )
    serve.set_defaults(func=_serve)

    warm = sub.add_parser(
        "warm-up",
        help="compile the engine into numba's cache (what every worker does before its "
        "first job; the Docker image runs it at build time)",
    )
    warm.set_defaults(func=_warm_up)

    submit = _remote(sub.add_parser("submit", help="queue a job on a running service"))
    submit.add_argument(
        "file", metavar="SCENE.json", help="a scene (or the process inputs); - for stdin"
    )
    submit.add_argument(
        "--process", default="simulate", help="process to run (default %(default)s)"
    )
    _add_wait(submit)
    submit.set_defaults(func=_submit)

    sweep = _remote(sub.add_parser("sweep", help="queue a parameter sweep on a running service"))
    sweep.add_argument("file", metavar="SWEEP.json", help="the sweep request; - for stdin")
    _add_wait(sweep)
    sweep.set_defaults(func=_sweep)

    status = _remote(
        sub.add_parser("status", help="a job's status (or the job list) on a running service")
    )
    status.add_argument("job", nargs="?", help="job id (omit for the list)")
    status.add_argument("--results", action="store_true", help="print the job's results instead")
    status.add_argument("--status", help="list only jobs in this state")
    status.add_argument("--process", help="list only jobs of this process")
    status.add_argument("--limit", type=int, default=20)
    status.add_argument("--offset", type=int, default=0)
    status.add_argument("--json", action="store_true", help="print the list as JSON")
    status.set_defaults(func=_status)

    dismiss = _remote(sub.add_parser("dismiss", help="dismiss a job (a running one is stopped)"))
    dismiss.add_argument("job")
    dismiss.set_defaults(func=_dismiss)

    _add_bench(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    import httpx
    from floclab.service.cli.client import ApiError
    from floclab.service.store.preflight import StartupError

    try:
        return int(args.func(args) or 0)
    except StartupError as exc:  # the service cannot start here: why, in one line
        print(f"floclab: {exc}", file=sys.stderr)
        return 1
    except ApiError as exc:
        print(f"floclab: {exc}", file=sys.stderr)
        for err in exc.problem.get("errors") or []:
            print(f"  {err['field']}: {err['message']}", file=sys.stderr)
        return 2
    except httpx.TransportError as exc:  # no answer at all: a service that is not there
        url = _service_of(exc) or getattr(args, "url", None) or "the service's URL"
        reason = str(exc) or type(exc).__name__
        print(
            f"floclab: cannot reach the service at {url}: {reason}\n"
            "  is `floclab serve` running there? (--url, or FLOCLAB_URL, names another)",
            file=sys.stderr,
        )
        return UNREACHABLE


#: exit status when the service does not answer (2: it answered with an error)
UNREACHABLE = 3


def _service_of(exc: Exception) -> str | None:
    """scheme://host:port of the request that got no answer (None if httpx has none)."""
    try:
        url = exc.request.url  # type: ignore[attr-defined]
    except (AttributeError, RuntimeError):  # httpx raises RuntimeError when it was not set
        return None
    return f"{url.scheme}://{url.netloc.decode()}"


if __name__ == "__main__":
    sys.exit(main())
