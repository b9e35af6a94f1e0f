"""``floclab validate``: every model against the shipped laboratory series (docs/model.md §13)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "validate",
        help="calibrate each model on laboratory series and predict the others (held-out errors)",
    )
    p.add_argument(
        "--models",
        default="paper,floclab,winterwerp,kuprenas",
        help="comma-separated models (default: all four)",
    )
    p.add_argument("--train", help="comma-separated series ids to calibrate on (one more scheme)")
    p.add_argument("--fit-n-f", action="store_true", help="fit n_f with the laws' level")
    p.add_argument(
        "--fit-bridge",
        action="store_true",
        help="fit the laws' bridge (U0/L over G, vortex size in Kolmogorov lengths) with their level",
    )
    p.add_argument(
        "--c-to-phi", choices=("volume", "spacing"), default="volume", help="the laws' c -> phi"
    )
    p.add_argument("--json", type=Path, help="write the whole result as JSON here")
    p.add_argument(
        "--write-calibrations",
        type=Path,
        help="write the shipped calibrations file with the joint calibrations and the measured "
        "defaults of predict (engine/data/calibrations.json)",
    )
    p.add_argument("--list", action="store_true", help="list the series and their conditions")
    p.add_argument(
        "--export-widths",
        type=Path,
        metavar="DATA_DIR",
        help="write the campaign's floc-size widths from a service's data folder (its newest "
        "successful hypercube campaign) to --widths-out and exit",
    )
    p.add_argument(
        "--partial",
        action="store_true",
        help="with --export-widths: take a campaign still running (its finished runs; the "
        "header says how many of how many)",
    )
    p.add_argument(
        "--widths-out",
        type=Path,
        help="where --export-widths writes (default: the package's engine/data/campaign_widths.csv)",
    )
    p.set_defaults(func=cmd_validate)


def cmd_validate(args: argparse.Namespace) -> int:
    from floclab.engine.validation import crossval, table
    from floclab.engine.validation.series import load_series

    if args.export_widths:
        return _export_widths(args)
    if args.list:
        for s in load_series():
            d = s.as_dict()
            print(
                f"{d['id']:<20} G {d['G_per_s']:>5g} 1/s  c {d['c_mg_l']:>5g} mg/l  "
                f"D_p {d['D_p_um']:>5.2f} um  salinity {d['salinity_ppt']}  history "
                f"{d['history']}  {','.join(d['statistics'])} ({d['weighting']})  "
                f"stated: {','.join(d['stated'])}"
            )
        return 0
    names = tuple(m.strip() for m in args.models.split(",") if m.strip())
    train = [t.strip() for t in args.train.split(",")] if args.train else None
    try:
        if train:
            load_series(train)
        result = crossval.validate(
            names,
            train=train,
            fit_n_f=args.fit_n_f,
            fit_bridge=args.fit_bridge,
            c_to_phi=args.c_to_phi,
        )
    except (KeyError, ValueError) as exc:
        raise SystemExit(f"floclab validate: {exc}") from None
    print(table.render(result))
    from floclab.engine.io.atomic import write_text

    if args.json:
        write_text(args.json, json.dumps(result))
    if args.write_calibrations:
        from floclab.engine.validation.joint import with_joint_calibrations

        path = args.write_calibrations
        doc = json.loads(path.read_text())
        write_text(path, json.dumps(with_joint_calibrations(doc, result), indent=1) + "\n")
        print(f"wrote {path}")
    return 0


def _campaign_summaries(
    data_dir: Path, partial: bool = False
) -> tuple[str, str, dict, int, list[tuple[str, dict]]]:
    """(campaign job id, its status, its request, its run count, [(run job id, run
    summary)] of its successful runs) of the newest successful hypercube sweep in a
    service's data folder (``partial``: the newest, finished or not), read from its
    SQLite jobs table (service/store/db.py) read-only, so a running service is not
    disturbed."""
    import sqlite3

    path = data_dir / "floclab.sqlite"
    if not path.is_file():
        raise SystemExit(f"floclab validate: {path}: no service database there")
    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        statuses = ("successful", "running") if partial else ("successful",)
        sweeps = con.execute(
            "SELECT id, inputs, status FROM jobs WHERE process = 'sweep' AND status IN "
            f"({','.join('?' * len(statuses))}) ORDER BY created DESC",
            statuses,
        ).fetchall()
        campaign = next(
            ((i, json.loads(x), st) for i, x, st in sweeps if "lhs" in json.loads(x)), None
        )
        if campaign is None:
            raise SystemExit(
                f"floclab validate: {path}: no {'' if partial else 'finished '}hypercube campaign"
            )
        n_runs = con.execute(
            "SELECT count(*) FROM jobs WHERE parent_id = ?", (campaign[0],)
        ).fetchone()[0]
        runs = con.execute(
            "SELECT id, outputs FROM jobs WHERE parent_id = ? AND status = 'successful'",
            (campaign[0],),
        ).fetchall()
    finally:
        con.close()
    summaries = [(i, json.loads(o)["summary"]) for i, o in runs if o]
    return campaign[0], campaign[2], campaign[1], int(n_runs), summaries


def _export_widths(args: argparse.Namespace) -> int:
    from floclab.engine.campaign.design import provenance
    from floclab.engine.io import shipped
    from floclab.engine.validation import campaign_width

    job_id, status, request, n_runs, summaries = _campaign_summaries(
        args.export_widths, args.partial
    )
    rows = campaign_width.rows_from_summaries(summaries)
    flags = " --partial" if args.partial else ""
    header = provenance(f"floclab validate --export-widths {args.export_widths}{flags}")
    header["campaign_job"] = job_id
    header["campaign_status"] = f"{status}: {len(summaries)} of its {n_runs} runs finished"
    header["request"] = json.dumps(request, sort_keys=True)
    header["runs"] = (
        f"{len(rows)} runs with a log-normal fit; "
        f"{len(campaign_width.usable(rows))} with at least {campaign_width.MIN_SIZES} floc sizes"
    )
    out = args.widths_out or shipped.data_path(shipped.CAMPAIGN_WIDTHS)
    campaign_width.write_csv(out, rows, header)
    print(f"wrote {out}: {header['runs']}")
    return 0
