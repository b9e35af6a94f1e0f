"""Engine sub-commands of `floclab`: `run` (one scene, locally), `export`, `study`.

    floclab run SCENE.json --out RUN.h5md --summary SUMMARY.json [--force]
    floclab export RUN.h5md --format gsd|lammps-dump [--out FILE] [--force]

SCENE.json is a Scene (see `floclab run --schema` or the README). Progress
goes to stderr: a bar redrawn in place on a terminal, plain lines (one per
10 %) otherwise, so a log file holds no carriage returns. Ctrl-C stops the
run between chunks and still writes the frames done so far (marked
completed = false), then exits with status 130. Neither command overwrites
an existing file without ``--force`` (exit status 2 before any work).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path


class ProgressBar:
    """A one-line text progress bar on a stream, redrawn at most 10 times/s."""

    def __init__(self, stream=sys.stderr, width: int = 30):
        self.stream, self.width = stream, width
        self.t0 = time.perf_counter()
        self.last = 0.0

    def __call__(self, fraction: float, t: float) -> None:
        now = time.perf_counter()
        if now - self.last < 0.1 and fraction < 1.0:
            return
        self.last = now
        filled = int(self.width * min(fraction, 1.0))
        elapsed = now - self.t0
        eta = elapsed * (1 - fraction) / fraction if fraction > 0 else float("nan")
        self.stream.write(
            f"\r[{'#' * filled}{'.' * (self.width - filled)}] {100 * fraction:5.1f}%"
            f"  t={t:9.3f}  {elapsed:7.1f}s elapsed, ~{eta:6.1f}s left "
        )
        self.stream.flush()

    def close(self) -> None:
        self.stream.write("\n")
        self.stream.flush()


class ProgressLines:
    """Progress as plain lines, one per ``step`` of the run (for logs and pipes)."""

    def __init__(self, stream=sys.stderr, step: float = 0.1):
        self.stream, self.step = stream, step
        self.t0 = time.perf_counter()
        self.next = step

    def __call__(self, fraction: float, t: float) -> None:
        if fraction + 1e-12 < self.next:
            return
        while self.next <= fraction + 1e-12:
            self.next += self.step
        elapsed = time.perf_counter() - self.t0
        self.stream.write(f"progress {100 * fraction:5.1f}%  t={t:.4g}  {elapsed:.1f}s\n")
        self.stream.flush()

    def close(self) -> None:
        pass


def progress_reporter(stream=None):
    """A redrawn bar when ``stream`` (default stderr) is a terminal, plain lines otherwise."""
    stream = stream if stream is not None else sys.stderr
    isatty = getattr(stream, "isatty", None)
    return ProgressBar(stream) if isatty is not None and isatty() else ProgressLines(stream)


def refuse_overwrite(path: str | Path | None, force: bool, command: str) -> bool:
    """Print why and return True when ``path`` exists and ``--force`` was not given."""
    if path is not None and Path(path).exists() and not force:
        print(f"floclab {command}: {path} exists; give --force to overwrite it", file=sys.stderr)
        return True
    return False


def _load_scene(path: str):
    from floclab.engine.dem.scene import Scene

    text = sys.stdin.read() if path == "-" else Path(path).read_text()
    return Scene.model_validate_json(text)


def cmd_run(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    if args.schema:
        from floclab.engine.dem.scene import Scene

        print(json.dumps(Scene.model_json_schema(), indent=2))
        return 0
    if not args.scene:
        print("floclab run: give SCENE.json (or --schema)", file=sys.stderr)
        return 2
    try:
        scene = _load_scene(args.scene)
    except ValidationError as err:
        print(f"floclab run: invalid scene {args.scene}:", file=sys.stderr)
        for e in err.errors():
            loc = ".".join(str(p) for p in e["loc"]) or "(scene)"
            print(f"  {loc}: {e['msg']}", file=sys.stderr)
        return 2
    except (OSError, ValueError) as err:
        print(f"floclab run: cannot read {args.scene}: {err}", file=sys.stderr)
        return 2

    if refuse_overwrite(args.out, args.force, "run") or refuse_overwrite(
        args.summary, args.force, "run"
    ):
        return 2
    if args.out and Path(args.out).suffix != ".h5md":
        print(
            f"floclab run: note: {args.out} does not end in .h5md, so "
            "MDAnalysis.Universe(path) will not recognise it",
            file=sys.stderr,
        )

    from floclab.engine.analysis.continuation import (
        simulate,  # after the cheap checks: it loads the numba kernels
    )
    from floclab.engine.dem.errors import SimulationError

    stop = {"flag": False}

    def on_sigint(signum, frame):
        stop["flag"] = True

    previous = signal.signal(signal.SIGINT, on_sigint)
    bar = None if args.quiet else progress_reporter()
    try:
        result = simulate(scene, progress=bar, should_stop=lambda: stop["flag"])
    except SimulationError as err:
        if bar:
            bar.close()
        print(f"floclab run: simulation failed: {err}", file=sys.stderr)
        return 1
    finally:
        signal.signal(signal.SIGINT, previous)
    if bar:
        bar.close()
    if args.out:
        from floclab.engine.io.h5md import write_result

        write_result(result, args.out)
    if args.summary:
        from floclab.engine.io.atomic import write_text

        summary = run_summary(result)
        write_text(args.summary, json.dumps(summary, indent=1))
        for warning in summary.get("warnings", []):
            print(f"floclab run: warning: {warning}", file=sys.stderr)
    st = result.stats
    print(
        f"{'stopped' if not result.completed else 'done'}: N={scene.n_particles} "
        f"t={result.t[-1]:g} steps={st['steps']} N_f {result.n_f[0]} -> {result.n_f[-1]} "
        f"({st['wall_seconds']:.2f} s, {st['particle_steps_per_second'] / 1e6:.1f} M "
        f"particle-steps/s)" + (f" -> {args.out}" if args.out else "")
    )
    return 0 if result.completed else 130


def run_summary(result) -> dict:
    """The --summary content: analysis.summarize plus the engine's counters.

    Keys include n_f, t, n_f_min, b, t_char (null when undefined), settled and
    warnings (also printed on stderr) and, for a two-particle scene, gap.
    """
    from floclab.engine.analysis.observables import summarize

    out = summarize(result)
    out["stats"] = result.stats
    out["scene"] = result.scene.model_dump(mode="json")
    return out


def cmd_export(args: argparse.Namespace) -> int:
    from floclab.engine.io.export import FORMATS, default_output, export
    from floclab.engine.io.h5md import read_result

    source = Path(args.run)
    target = Path(args.out) if args.out else default_output(source, args.format)
    if target.resolve() == source.resolve():
        print(f"floclab export: {target} is the input file", file=sys.stderr)
        return 2
    if refuse_overwrite(target, args.force, "export"):
        return 2
    try:
        result = read_result(source)
    except (OSError, KeyError, ValueError) as err:
        print(f"floclab export: cannot read {source}: {err}", file=sys.stderr)
        return 2
    export(result, target, args.format)
    print(
        f"{result.n_frames} frames of {result.n_particles} particles -> {target} "
        f"({args.format}, {FORMATS[args.format]})"
    )
    return 0


def cmd_study(args: argparse.Namespace) -> int:
    from floclab.engine.bench import studies

    if args.study == "tc":
        res = studies.contact_time_study(
            seeds=args.seeds, t_end=args.t_end, tc_over_d=tuple(args.tc_over_d)
        )
    else:
        res = studies.time_step_study(
            seeds=args.seeds, t_end=args.t_end, substeps=tuple(args.substeps)
        )
    print(json.dumps(res, indent=2) if args.json else studies.format_study(res))
    return 0


def register(subparsers) -> None:
    run = subparsers.add_parser(
        "run",
        help="run one scene locally (progress bar; writes H5MD and a JSON summary)",
        description="Run SCENE.json locally. Ctrl-C stops between chunks and keeps the frames.",
    )
    run.add_argument("scene", nargs="?", help="scene JSON file ('-' for stdin)")
    run.add_argument(
        "--out", help="trajectory file to write (H5MD; name it RUN.h5md for MDAnalysis)"
    )
    run.add_argument("--summary", help="JSON summary to write (n_f, t, n_f_min, b, t_char, gap)")
    run.add_argument("--force", action="store_true", help="overwrite --out / --summary files")
    run.add_argument("--quiet", action="store_true", help="no progress output")
    run.add_argument("--schema", action="store_true", help="print the scene JSON schema and exit")
    run.set_defaults(func=cmd_run)

    from floclab.engine.io.export import FORMATS

    exp = subparsers.add_parser(
        "export",
        help="convert a trajectory for OVITO / VMD (GSD or LAMMPS dump)",
        description="Convert RUN.h5md to a format OVITO and VMD open directly. Values stay "
        "dimensionless (lengths in L, velocities in U0); see floclab.engine.io.export.",
    )
    exp.add_argument("run", metavar="RUN.h5md", help="trajectory written by run or the service")
    exp.add_argument("--format", choices=list(FORMATS), required=True, help="output format")
    exp.add_argument("--out", help="output file (default: RUN with the format's extension)")
    exp.add_argument("--force", action="store_true", help="overwrite the output file")
    exp.set_defaults(func=cmd_export)

    study = subparsers.add_parser("study", help="numerical studies of the engine")
    which = study.add_subparsers(dest="study", required=True)
    tc = which.add_parser("tc", help="convergence of N_f,min and b in the contact time T_c")
    tc.add_argument("--tc-over-d", type=float, nargs="+", default=[0.16, 0.08, 0.04, 0.02])
    dt = which.add_parser("dt", help="convergence of N_f,min and b in the time step (T_c fixed)")
    dt.add_argument("--substeps", type=int, nargs="+", default=[5, 10, 20, 40])
    for p in (tc, dt):
        p.add_argument("--seeds", type=int, default=5)
        p.add_argument("--t-end", type=float, default=100.0)
        p.add_argument("--json", action="store_true")
        p.set_defaults(func=cmd_study)
