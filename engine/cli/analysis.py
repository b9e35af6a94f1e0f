"""Command-line analysis: ``floclab analyze``, ``floclab predict``, ``floclab calibrate``.

:func:`register` adds the three subcommands to an argparse ``subparsers``
object (the top-level parser lives in service/cli/main.py). Each sets
``func(args) -> int`` (exit code) as its default. Tables go to stdout,
``--json`` prints the full JSON instead, ``--plot-dir DIR`` writes PNGs.

* ``analyze RUN.h5 [RUN.h5 ...]``: summary of each saved run (read with
  floclab.engine.io.h5md.read_result) and, for several runs, their ensemble.
* ``predict``: the law for one suspension, from flags (SI units, or the
  ``--D-p-um`` / ``--c-mg-l`` conveniences; dimensionless with ``--St`` etc.)
  or from a JSON file holding a PredictRequest. ``--server URL`` runs the
  same request on a service and prints the returned outputs: through the
  ``remote_predict(url, request) -> outputs`` that the service's command line
  (floclab.service.cli, the only HTTP client) sets as the parser's default;
  the engine itself speaks no HTTP.
* ``calibrate``: fit a model (or ``all``) on ``--lab-data`` or a CSV
  (Time_min or t_s column, D50_micron or D_um column).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TextIO

from pydantic import ValidationError


def register(subparsers) -> None:
    """Add the analyze, predict and calibrate subcommands."""
    p = subparsers.add_parser("analyze", help="summarise saved runs (N_f fit, floc sizes)")
    p.add_argument("runs", nargs="+", type=Path, help="H5MD trajectory files")
    _common(p)
    p.set_defaults(func=cmd_analyze)

    p = subparsers.add_parser(
        "predict",
        help="floc size vs time from the fitted law",
        epilog=UNITS_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--json-file", type=Path, help="a PredictRequest as JSON (flags then ignored)")
    p.add_argument("--server", help="service base URL: run the prediction there")
    phys = p.add_argument_group("physical inputs (SI, see Units below)")
    for flag, helptext in (
        ("--G", "shear rate [1/s]"),
        ("--c", "mass concentration [kg/m^3]"),
        ("--c-mg-l", "mass concentration [mg/l] (instead of --c)"),
        ("--D-p", "primary particle diameter D_p [m]"),
        ("--D-p-um", "primary particle diameter D_p [um] (instead of --D-p)"),
        ("--rho-p", "particle density rho_p [kg/m^3] (default 2650)"),
        ("--rho-f", "fluid density rho_f [kg/m^3] (default 998.2)"),
        ("--mu", "dynamic viscosity mu [Pa s] (default 1e-3)"),
        ("--A-H", "Hamaker constant A_H [J] (default 1e-20)"),
        ("--W", "settling number W [-] (default: from the Stokes settling velocity)"),
    ):
        phys.add_argument(flag, type=float, help=helptext)
    dim = p.add_argument_group("dimensionless inputs (instead of physical; model units)")
    for flag, helptext in (
        ("--St", "Stokes number St [-]"),
        ("--Co", "cohesive number Co [-]"),
        ("--D", "particle diameter D [L] (by the vortex size L)"),
        ("--phi", "pseudo volume fraction phi [-]"),
        ("--rho-s", "density ratio rho_s = rho_p / rho_f [-]"),
        ("--N", "particles in the simulation box N [-] (caps N_max; omit for a suspension)"),
    ):
        dim.add_argument(flag, type=float, help=helptext)
    p.add_argument("--n-f", type=float, default=2.0, help="fractal dimension n_f [-] (default 2)")
    p.add_argument(
        "--a1", type=float, help="calibration factor a1 of N_max [-] (default: the calibration's)"
    )
    p.add_argument(
        "--a2", type=float, help="calibration factor a2 of b [-] (default: the calibration's)"
    )
    p.add_argument(
        "--law", default="paper", help="law id [-] (local: 'paper' or 'floclab', the shipped ones)"
    )
    p.add_argument(
        "--calibration",
        help="calibration id (local: the shipped lab-<law> ones; 'none': a1 = a2 = 1); "
        "default: the law's calibration on the laboratory series unless --a1/--a2 are given",
    )
    p.add_argument(
        "--t",
        type=float,
        nargs="+",
        help="output times [s] (physical inputs) or [L/U0] (dimensionless inputs)",
    )
    p.add_argument(
        "--n-t", type=int, default=11, help="points of the default time grid [-] (default 11)"
    )
    p.add_argument(
        "--D-0",
        type=float,
        help="initial floc size D_0 [m] (physical inputs) or [L] (dimensionless inputs)",
    )
    _common(p)
    p.set_defaults(func=cmd_predict)

    p = subparsers.add_parser(
        "calibrate",
        help="fit a floc-size model to a measured series",
        epilog=UNITS_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--model",
        choices=["winterwerp", "kuprenas", "paper", "all"],
        default="all",
        help="model to fit [-]: k_A', k_B' of Winterwerp or Kuprenas, a1, a2 of the paper's "
        "law, or all three (default)",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument(
        "--lab-data",
        action="store_true",
        help="the laboratory series shipped with floclab (Strom's lab, PS2; its conditions "
        "fill every input not given)",
    )
    src.add_argument(
        "--csv",
        type=Path,
        help="CSV of a measured series: time column Time_min [min] or t_s [s], size column "
        "D50_micron or D_um [um]",
    )
    for flag, helptext in CALIBRATE_FLAGS:
        p.add_argument(flag, type=float, help=helptext)
    p.add_argument(
        "--loss",
        choices=["linear", "log"],
        default="linear",
        help="residuals [-]: model - measured in um (linear) or ln(model / measured) (log)",
    )
    _common(p)
    p.set_defaults(func=cmd_calibrate)


#: One unit convention for every flag of predict and calibrate (also docs/analysis.md).
UNITS_EPILOG = """\
Units: every physical flag is in SI base units (m, s, kg/m^3, 1/s, N, J,
Pa s); a flag in another unit says so in its name (--D-p-um, --c-mg-l,
--D0-um). [-] marks a dimensionless number; dimensionless inputs (--St, ...)
are in model units (lengths in L, times in L/U0). Tables print floc sizes in
um and times in s, with the unit in each column's name.
"""

#: how the table names the coefficients (the docs' symbols; JSON keys stay k_A, k_B)
COEFFICIENT_NAMES = {"k_A": "k_A'", "k_B": "k_B'"}

#: calibrate's physical flags (dest name -> CalibrationRequest field in calibration_requests)
CALIBRATE_FLAGS = (
    ("--G", "shear rate G [1/s]"),
    ("--c", "mass concentration c [kg/m^3]"),
    ("--c-mg-l", "mass concentration c [mg/l] (instead of --c)"),
    ("--D-p", "primary particle diameter D_p [m]"),
    ("--D-p-um", "primary particle diameter D_p [um] (instead of --D-p)"),
    ("--rho-p", "particle density rho_p [kg/m^3] (default 2650)"),
    ("--n-f", "fractal dimension n_f [-] (default 2)"),
    ("--c2", "Kuprenas c2 [-] in q = q0 + c2 D/eta (default 1.5)"),
    ("--t0", "start time t0 of the model [s] (default: the first measurement)"),
    ("--D0", "floc size D0 at t0 [m] (default: the first measurement)"),
    ("--D0-um", "floc size D0 at t0 [um] (instead of --D0)"),
    ("--F-y", "floc yield strength F_y [N] (default 1e-10)"),
)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--plot-dir", type=Path, help="write PNG figures into this folder")


def _either(args, si: str, other: str, factor: float, what: str) -> float | None:
    """The SI value of a flag given in SI (``si``) or in another unit (``other``)."""
    a, b = getattr(args, si), getattr(args, other)
    if a is not None and b is not None:
        raise ValueError(
            f"give {what} once: --{si.replace('_', '-')} or --{other.replace('_', '-')}"
        )
    return a if a is not None else (b * factor if b is not None else None)


def _fail(err: Exception, err_out: TextIO) -> int:
    if isinstance(err, ValidationError):
        for e in err.errors():
            loc = ".".join(str(x) for x in e["loc"]) or "request"
            print(f"error: {loc}: {e['msg']}", file=err_out)
    else:
        print(f"error: {err}", file=err_out)
    return 2


def _fmt(v) -> str:
    if v is None:
        return "undefined"
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def _table(rows: Sequence[tuple[str, object]], out: TextIO) -> None:
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{width}}  {_fmt(v)}", file=out)


# ------------------------------------------------------------------- analyze
def analyze_results(results, names=None, *, as_json=False, plot_dir=None, out=sys.stdout) -> dict:
    """Summaries (and ensemble for several) of Result objects; prints, plots, returns."""
    from floclab.engine.analysis import (
        observables,  # lazily: scipy and matplotlib are slow to import
    )
    from floclab.engine.plots import figures

    names = names or [f"run{i}" for i in range(len(results))]
    summaries = [observables.summarize(r) for r in results]
    report = {"runs": dict(zip(names, summaries))}
    if len(summaries) > 1:
        report["ensemble"] = observables.ensemble(summaries)
    if plot_dir is not None:
        plot_dir = Path(plot_dir)
        plot_dir.mkdir(parents=True, exist_ok=True)
        for name, s in zip(names, summaries):
            figures.plot_nf(
                s["t"], s["n_f"], s["fit"], title=name, path=plot_dir / f"{name}_nf.png"
            )
            figures.plot_size_distribution(
                s["size_distribution"], title=name, path=plot_dir / f"{name}_fsd.png"
            )
    if as_json:
        print(json.dumps(report, indent=1), file=out)
        return report
    for name, s in zip(names, summaries):
        ln = s["size_distribution"]["lognormal"]
        print(f"== {name}", file=out)
        _table(
            [
                ("N", s["n_particles"]),
                ("completed", s["completed"]),
                ("window", f"{s['window'][0]:g}..{s['window'][1]:g}"),
                ("N_f,int", s["n_f_int"]),
                ("N_f,min", s["n_f_min"]),
                ("b", s["b"]),
                ("t_char", s["t_char"]),
                ("unsettled at window [flocs]", s["fit"]["unsettled"]),
                ("settled", "yes" if s["settled"] else "NO"),
                ("N_max = N/N_f,min", s["n_max"]),
                ("log-normal mu", ln["mu"]),
                ("log-normal sigma", ln["sigma"]),
                ("log-normal KS", ln["ks"]),
            ],
            out,
        )
        for w in s.get("warnings", []):
            print(f"warning: {w}", file=out)
    if "ensemble" in report:
        e = report["ensemble"]
        print(f"== ensemble of {e['n_runs']} runs (mean +- std)", file=out)
        rows = []
        for key in ("n_f_min", "b", "t_char", "n_max", "lognormal_mu", "lognormal_sigma"):
            if key in e and e[key]["n"]:
                rows.append((key, f"{e[key]['mean']:.6g} +- {e[key]['std']:.3g} (n={e[key]['n']})"))
        rows.append(("t_char undefined", e["t_char_undefined"]))
        rows.append(("runs not settled", e["unsettled_runs"]))
        _table(rows, out)
    return report


def cmd_analyze(args, out: TextIO = sys.stdout, err_out: TextIO = sys.stderr) -> int:
    try:
        from floclab.engine.io.h5md import read_result

        results = [read_result(path) for path in args.runs]
        analyze_results(
            results, [p.stem for p in args.runs], as_json=args.json, plot_dir=args.plot_dir, out=out
        )
    except (ValueError, OSError, ValidationError) as err:
        return _fail(err, err_out)
    return 0


# ------------------------------------------------------------------- predict
def predict_body(args) -> dict:
    """The PredictRequest (as a dict) described by the predict flags."""
    if args.json_file is not None:
        doc = json.loads(Path(args.json_file).read_text())
        return doc.get("inputs", doc) if isinstance(doc, dict) else doc
    dim_flags = {
        "St": args.St,
        "Co": args.Co,
        "D": args.D,
        "phi": args.phi,
        "rho_s": args.rho_s,
        "N": args.N,
    }
    body: dict = {"n_f": args.n_f, "law": args.law, "n_t": args.n_t}
    for key in ("a1", "a2", "calibration"):
        if getattr(args, key) is not None:
            body[key] = getattr(args, key)
    if args.t is not None:
        body["t"] = args.t
    if args.D_0 is not None:
        body["D_0"] = args.D_0
    if any(v is not None for v in dim_flags.values()):
        body["dimensionless"] = {k: v for k, v in dim_flags.items() if v is not None}
        if args.W is not None:
            body["dimensionless"]["W"] = args.W
        return body
    phys = {
        "G": args.G,
        "rho_p": args.rho_p,
        "rho_f": args.rho_f,
        "mu": args.mu,
        "A_H": args.A_H,
        "W": args.W,
    }
    phys["c"] = _either(args, "c", "c_mg_l", 1e-3, "the concentration")
    phys["D_p"] = _either(args, "D_p", "D_p_um", 1e-6, "D_p")
    body["physical"] = {k: v for k, v in phys.items() if v is not None}
    return body


def cmd_predict(args, out: TextIO = sys.stdout, err_out: TextIO = sys.stderr) -> int:
    from floclab.engine import laws  # lazily: scipy and matplotlib are slow to import
    from floclab.engine.plots import figures

    try:
        body = predict_body(args)
        if args.server:
            remote = getattr(args, "remote_predict", None)
            if remote is None:
                raise ValueError("--server needs the service's command line (floclab predict)")
            try:
                result = remote(args.server, body)
            except Exception as err:  # a connection's errors: report, do not trace back
                if isinstance(err, ValueError):
                    raise
                raise ValueError(f"could not reach {args.server}: {err}") from err
        else:
            result = laws.predict(laws.PredictRequest.model_validate(body))
    except (ValueError, OSError, ValidationError) as err:
        return _fail(err, err_out)
    if args.plot_dir is not None and isinstance(result, dict) and "law" in result:
        Path(args.plot_dir).mkdir(parents=True, exist_ok=True)
        figures.plot_prediction(result, path=Path(args.plot_dir) / "predict.png")
    if args.json or not isinstance(result, dict) or "Nbar" not in result:
        print(json.dumps(result, indent=1), file=out)
        return 0
    rows = [(k, v) for k, v in result["dimensionless"].items()]
    rows += [("N_max", result["N_max"]), ("b", result["b"])]
    physical = "D_f_um" in result
    if physical:
        rows += [("b [1/s]", result["b_per_s"]), ("D_f,eq [um]", result["D_f_eq_um"])]
    else:
        rows += [("D_f,eq [L]", result["D_f_eq"])]
    _table(rows, out)
    for w in result.get("warnings", []):
        print(f"warning: {w}", file=out)
    ts, ds = (result["t_s"], result["D_f_um"]) if physical else (result["t"], result["D_f"])
    print(
        f"{'t [s]' if physical else 't [L/U0]':>14}  {'D_f [um]' if physical else 'D_f [L]':>12}  "
        f"{'Nbar':>10}",
        file=out,
    )
    for t, d, n in zip(ts, ds, result["Nbar"]):
        print(f"{t:>14.6g}  {d:>12.6g}  {n:>10.5g}", file=out)
    return 0


# ----------------------------------------------------------------- calibrate
def calibration_requests(args) -> list[dict]:
    """CalibrationRequest dicts described by the calibrate flags."""
    from floclab.engine.calibration import (
        fit as calibrate,  # lazily: scipy and matplotlib are slow to import
    )

    models = ["winterwerp", "kuprenas", "paper"] if args.model == "all" else [args.model]
    base: dict = {"loss": args.loss}
    # The CLI takes SI (UNITS_EPILOG); the request keeps its own units (D0 in um).
    values = {
        "G": args.G,
        "c": _either(args, "c", "c_mg_l", 1e-3, "the concentration"),
        "D_p": _either(args, "D_p", "D_p_um", 1e-6, "D_p"),
        "rho_p": args.rho_p,
        "n_f": args.n_f,
        "c2": args.c2,
        "t0": args.t0,
        "F_y": args.F_y,
    }
    D0_m = _either(args, "D0", "D0_um", 1e-6, "D0")
    if D0_m is not None and D0_m >= 1e-2:
        raise ValueError(f"--D0 is in m (SI): {D0_m:g} m is no floc size; in um use --D0-um")
    values["D0"] = None if D0_m is None else D0_m * 1e6
    base.update({k: v for k, v in values.items() if v is not None})
    if args.lab_data:
        base["use_lab_data"] = True
    else:
        series = calibrate.read_series_csv(args.csv)
        base["t"] = series["t_s"].tolist()
        base["D"] = series["D50_um"].tolist()
    return [{"model": m, **base} for m in models]


def cmd_calibrate(args, out: TextIO = sys.stdout, err_out: TextIO = sys.stderr) -> int:
    from floclab.engine.calibration import (
        fit as calibrate,  # lazily: scipy and matplotlib are slow to import
    )
    from floclab.engine.plots import figures

    try:
        results = [calibrate.calibrate(req) for req in calibration_requests(args)]
    except (ValueError, OSError, ValidationError, RuntimeError) as err:
        return _fail(err, err_out)
    if args.plot_dir is not None:
        Path(args.plot_dir).mkdir(parents=True, exist_ok=True)
        figures.plot_calibration(results, path=Path(args.plot_dir) / "calibration.png")
    if args.json:
        print(json.dumps(results, indent=1), file=out)
        return 0
    print(
        f"{'model':<11} {'coef':<4} {'value':>12} {'std err':>11} {'rms [um]':>9} "
        f"{'D_eq [um]':>10} {'late err':>9}",
        file=out,
    )
    for r in results:
        for i, (k, v) in enumerate(r["coefficients"].items()):
            tail = (
                (
                    f"{r['residual_rms_um']:>9.3g} {r['equilibrium_um']:>10.4g} "
                    f"{100 * r['late_time']['rel_error']:>8.2f}%"
                )
                if i == 0
                else ""
            )
            print(
                f"{r['model'] if i == 0 else '':<11} {COEFFICIENT_NAMES.get(k, k):<4} {v:>12.5g} "
                f"{r['standard_errors'][k]:>11.3g} {tail}",
                file=out,
            )
    return 0
