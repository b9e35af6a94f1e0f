"""``floclab campaign`` and ``floclab fit-law``: the paper's study through the service.

``floclab campaign`` submits the campaign (engine.campaign.campaign_request:
300 Latin-hypercube points over Table 1 times 5 seeds, t_end = 200, each run
continued until settled up to 3 t_end: ``--settle-cap``) as ONE
sweep, with an idempotency key derived from the request, so running the
command again attaches to the same campaign instead of starting another.
``--wait`` follows it (a progress bar on a terminal, one line per percent
otherwise); ``--export DIR`` writes its per-run records as CSV;
``--reproduce`` does everything that produces the files floclab ships
(engine.shipped): the campaign and the one-at-a-time sweeps around the paper
case, their records CSVs, the law fitted from the campaign, the comparison
of the laws and the default calibrations, into the package's data folder
(or ``--export DIR``).

``floclab campaign-records DATA_DIR --like RECORDS.csv --out NEW.csv`` writes
the records of the sweeps a records CSV came from (its ``campaign_job`` or
``oat_jobs`` header) again, from the runs' trajectories in the service's
data folder with the current estimator (engine.campaign.rerecord: the
service's summarize + record_of, nothing re-run); ``--cap T`` gives the
records the campaign would have had with its runs capped at T.

``floclab fit-law RECORDS.csv --out LAW.json`` fits floclab's law locally
from a records CSV (``--oat OAT.csv`` fits the one-at-a-time runs with them,
``--validate`` adds the cross-validated figures); ``--shipped DIR --oat
OAT.csv`` writes the law (validated), the comparison and the calibrations as
shipped, the one command behind a refit on new records; with ``--job ID`` it
submits a fit-law job on the service instead.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path
from typing import Any

from floclab.engine.io import shipped
from floclab.engine.io.atomic import write_text

#: id under which the shipped law is served
FLOCLAB_LAW_ID = "floclab"


def campaign_key(request: dict) -> str:
    """The idempotency key of a campaign request (same request, same job)."""
    blob = json.dumps(request, sort_keys=True, separators=(",", ":"))
    return "campaign-" + hashlib.sha256(blob.encode()).hexdigest()[:24]


def _bar(info: dict, width: int = 30) -> str:
    pct = int(info.get("progress") or 0)
    filled = int(round(width * pct / 100))
    return (
        f"[{'#' * filled}{'.' * (width - filled)}] {pct:3d} %  {info['status']}  "
        f"{info.get('message') or ''}"
    )


def follow(client, job_id: str, *, timeout: float, stream=None) -> dict:
    """Follow a job to its end: a bar redrawn in place on a terminal, else plain lines.

    A dropped connection (the service restarting, a reset) is retried until
    ``timeout``: the job is in the queue, not in this connection.
    """
    stream = stream or sys.stderr
    tty = stream.isatty()
    last: list[Any] = [None]
    t0 = time.monotonic()

    def show(info: dict) -> None:
        if tty:
            line = f"{_bar(info)}  {time.monotonic() - t0:6.0f} s"[:100]
            if line != last[0]:
                print(f"\r{line:100}", end="", file=stream, flush=True)
                last[0] = line
            return
        state = (info["status"], int(info.get("progress") or 0))
        if state != last[0]:
            print(
                f"{time.monotonic() - t0:7.0f} s  {info['status']:>10} {state[1]:3d} %  "
                f"{info.get('message') or ''}",
                file=stream,
                flush=True,
            )
            last[0] = state

    import httpx

    deadline = time.monotonic() + timeout
    while True:
        try:
            final = client.wait(
                job_id, timeout=max(deadline - time.monotonic(), 0.0), poll=1.0, on_update=show
            )
            break
        except httpx.TransportError as exc:  # a dropped connection: the job goes on, ask again
            if time.monotonic() > deadline:
                raise
            print(f"\n(connection to the service lost: {exc}; retrying)", file=stream, flush=True)
            time.sleep(2.0)
    if tty:
        print(file=stream)
    return final


def export_records(client, job_id: str, folder: Path, *, command: str) -> Path:
    """Write the campaign's per-run records (GET .../results/records.json) as CSV."""
    from floclab.engine.campaign.design import provenance, write_records_csv

    doc = client.get(f"/jobs/{job_id}/results/records.json")
    header = provenance(command)
    header["campaign_job"] = job_id
    header["request"] = json.dumps(doc.get("request"), sort_keys=True)
    header["runs"] = f"{len(doc['records'])} records; {len(doc.get('failed') or [])} failed"
    path = folder / shipped.RECORDS
    write_records_csv(path, doc["records"], header=header)
    return path


def fit_records(
    records_csv: Path,
    *,
    law_id: str,
    name: str,
    n_boot: int,
    seed: int,
    command: str,
    oat_csv: Path | None = None,
    validate: bool = False,
) -> dict:
    """The law document fitted from a records CSV (and the one-at-a-time runs with it):
    {id, name, provenance, law} and, with ``validate``, the figures of
    engine.laws.validation.validate under ``validation``."""
    from floclab.engine.campaign.design import provenance, read_records_csv
    from floclab.engine.laws.floclab_form import fit_floclab_law

    records, header = read_records_csv(records_csv)
    records = [r for r in records if r.get("n_f_min") is not None]
    oat: list[dict] = []
    if oat_csv is not None and oat_csv.is_file():
        oat = [r for r in read_records_csv(oat_csv)[0] if r.get("n_f_min") is not None]
    law = fit_floclab_law(
        records, oat_records=oat, law_id=law_id, description=name, n_boot=n_boot, seed=seed
    )
    prov: dict[str, Any] = {**provenance(command)}
    prov["records"] = str(records_csv.name)
    prov["records_header"] = header
    if oat:
        prov["oat_records"] = str(oat_csv.name) if oat_csv is not None else ""
    doc = {"id": law_id, "name": name, "provenance": prov, "law": law.model_dump(mode="json")}
    if validate:
        from floclab.engine.laws.validation import validate as validate_law

        print(
            "validating (cross-validation by design point, held-out regions) ...", file=sys.stderr
        )
        doc["validation"] = validate_law(law, records, oat, seed=seed)
    return doc


def export_oat(client, job_ids: dict[str, str], folder: Path, *, command: str) -> Path:
    """Write the one-at-a-time sweeps' records (all six, one CSV)."""
    from floclab.engine.campaign.design import provenance, write_records_csv

    records = []
    for job_id in job_ids.values():
        records += client.get(f"/jobs/{job_id}/results/records.json")["records"]
    header = provenance(command)
    header["oat_jobs"] = json.dumps(job_ids, sort_keys=True)
    path = folder / shipped.OAT_RECORDS
    write_records_csv(path, records, header=header)
    return path


def write_shipped(
    folder: Path, records_csv: Path, oat_csv: Path | None, *, n_boot: int, command: str
):
    """Fit floclab's law, compare the laws and calibrate them: the files floclab ships."""
    from floclab.engine.campaign.design import read_records_csv
    from floclab.engine.laws import FittedLaw
    from floclab.engine.laws import comparison as law_comparison

    status = read_records_csv(records_csv)[1].get("status")
    name = "floclab's law, fitted on the campaign"
    if status:  # e.g. a partial campaign: the law says so
        name += f" ({status.split('(')[0].strip()})"
    doc = fit_records(
        records_csv,
        law_id=FLOCLAB_LAW_ID,
        name=name,
        n_boot=n_boot,
        seed=0,
        command=command,
        oat_csv=oat_csv,
        validate=True,
    )
    write_text(folder / shipped.LAW, json.dumps(doc, indent=1) + "\n")
    print(f"law: {folder / shipped.LAW}", file=sys.stderr)
    records, header = read_records_csv(records_csv)
    oat = read_records_csv(oat_csv)[0] if oat_csv is not None and oat_csv.is_file() else None
    law = FittedLaw.model_validate(doc["law"])
    comparison = law_comparison.compare_laws(
        records, oat, fitted={"floclab": law}, n_boot=n_boot, seed=0
    )
    comparison["floclab_validation"] = doc.get("validation")
    comparison["provenance"] = {**doc["provenance"], "records_header": header}
    write_text(folder / shipped.COMPARISON, json.dumps(comparison, indent=1) + "\n")
    print(f"comparison: {folder / shipped.COMPARISON}", file=sys.stderr)
    _write_calibrations(folder, doc)


def _campaign(args: argparse.Namespace) -> int:
    from floclab.engine.campaign.design import campaign_request, oat_requests
    from floclab.service.cli.client import Client

    cap = args.settle_cap if args.settle_cap > 0 else None
    request = campaign_request(
        n_points=args.points,
        n_seeds=args.seeds,
        t_end=args.t_end,
        design_seed=args.design_seed,
        settle_cap=cap,
    )
    command = "floclab " + " ".join(sys.argv[1:]) if sys.argv[1:] else "floclab campaign"
    with Client(args.url) as client:
        if args.job:
            info = client.job(args.job)
        else:
            info = client.submit("sweep", request, idempotency_key=campaign_key(request))
            print(f"campaign job {info['jobID']}", file=sys.stderr)
        job_id = info["jobID"]
        oat_jobs: dict[str, str] = {}
        if args.reproduce:
            oats = oat_requests(n_seeds=args.seeds, t_end=args.t_end, settle_cap=cap)
            for name, oat in oats.items():
                oat_info = client.submit("sweep", oat, idempotency_key=campaign_key(oat))
                oat_jobs[name] = oat_info["jobID"]
            print(f"one-at-a-time sweeps {oat_jobs}", file=sys.stderr)
        wait = args.wait or args.export or args.reproduce
        if not wait:
            print(json.dumps(info, indent=2))
            return 0
        final = follow(client, job_id, timeout=args.timeout)
        print(json.dumps({k: final.get(k) for k in ("jobID", "status", "message")}, indent=2))
        if final["status"] != "successful":
            return 1
        for oat_id in oat_jobs.values():
            if follow(client, oat_id, timeout=args.timeout)["status"] != "successful":
                return 1
        folder = args.export or (shipped.data_folder() if args.reproduce else None)
        if folder is None:
            return 0
        folder = Path(folder)
        path = export_records(client, job_id, folder, command=command)
        print(f"records: {path}", file=sys.stderr)
        if not args.reproduce:
            return 0
        oat_path = export_oat(client, oat_jobs, folder, command=command)
        print(f"one-at-a-time records: {oat_path}", file=sys.stderr)
        write_shipped(folder, path, oat_path, n_boot=args.n_boot, command=command)
    return 0


def _campaign_records(args: argparse.Namespace) -> int:
    from floclab.service.cli.records import main

    return main(args)


def _write_calibrations(folder: Path, law_doc: dict) -> None:
    from floclab.engine.laws import FittedLaw
    from floclab.service.store.calibrations import compute_defaults

    law = FittedLaw.model_validate(law_doc["law"])
    doc = compute_defaults({law.id: law})
    write_text(folder / shipped.CALIBRATIONS, json.dumps(doc, indent=1) + "\n")
    print(f"calibrations: {folder / shipped.CALIBRATIONS}", file=sys.stderr)


def _fit_law(args: argparse.Namespace) -> int:
    command = "floclab " + " ".join(sys.argv[1:]) if sys.argv[1:] else "floclab fit-law"
    if args.job:
        from floclab.service.cli.client import Client

        with Client(args.url) as client:
            inputs = {"job_ids": args.job, "options": {"n_boot": args.n_boot, "seed": args.seed}}
            if args.name:
                inputs["name"] = args.name
            info = client.submit("fit-law", inputs)
            final = follow(client, info["jobID"], timeout=args.timeout)
            print(
                json.dumps(
                    client.results(info["jobID"]) if final["status"] == "successful" else final,
                    indent=2,
                )
            )
            return 0 if final["status"] == "successful" else 1
    if args.records is None:
        raise SystemExit("floclab fit-law: give a records CSV, or --job ID for the service")
    if args.shipped:
        folder = Path(args.shipped)
        oat = Path(args.oat) if args.oat else None
        write_shipped(folder, Path(args.records), oat, n_boot=args.n_boot, command=command)
        return 0
    doc = fit_records(
        Path(args.records),
        law_id=args.id,
        name=args.name or f"fitted on {Path(args.records).name}",
        n_boot=args.n_boot,
        seed=args.seed,
        command=command,
        oat_csv=Path(args.oat) if args.oat else None,
        validate=args.validate,
    )
    text = json.dumps(doc, indent=1) + "\n"
    if args.out:
        write_text(args.out, text)
        print(f"law: {args.out}", file=sys.stderr)
    else:
        sys.stdout.write(text)
    return 0


def register(sub) -> None:
    from floclab.engine.campaign.design import (
        CAMPAIGN_POINTS,
        CAMPAIGN_SEEDS,
        CAMPAIGN_SETTLE_CAP,
        CAMPAIGN_T_END,
        DESIGN_SEED,
    )
    from floclab.service.cli.client import default_url

    def remote(parser: argparse.ArgumentParser) -> None:
        parser.add_argument(
            "--url",
            "--server",
            dest="url",
            default=default_url(),
            help="service URL (default $FLOCLAB_URL or %(default)s)",
        )
        parser.add_argument(
            "--timeout", type=float, default=24 * 3600, help="give up waiting after this many s"
        )

    camp = sub.add_parser(
        "campaign",
        help="the paper's study as one sweep on a running service (resumable)",
        description=__doc__.split("\n\n")[1],
    )
    remote(camp)
    camp.add_argument("--points", type=int, default=CAMPAIGN_POINTS, help="%(default)s")
    camp.add_argument("--seeds", type=int, default=CAMPAIGN_SEEDS, help="%(default)s")
    camp.add_argument("--t-end", type=float, default=CAMPAIGN_T_END, help="%(default)s")
    camp.add_argument("--design-seed", type=int, default=DESIGN_SEED, help="%(default)s")
    camp.add_argument(
        "--settle-cap",
        type=float,
        default=CAMPAIGN_SETTLE_CAP,
        help="continue unsettled runs up to this many t_end (0: runs of fixed length; "
        "default %(default)s)",
    )
    camp.add_argument("--wait", action="store_true", help="follow the campaign until it ends")
    camp.add_argument("--job", help="an existing campaign job to follow or export")
    camp.add_argument("--export", type=Path, metavar="DIR", help=f"write DIR/{shipped.RECORDS}")
    camp.add_argument(
        "--reproduce",
        action="store_true",
        help="campaign, records, law and default calibrations into engine/data "
        "(or --export DIR): the files floclab ships",
    )
    camp.add_argument("--n-boot", type=int, default=1000, help="bootstrap resamples of the fit")
    camp.set_defaults(func=_campaign)

    rec = sub.add_parser(
        "campaign-records",
        help="a campaign's records again, from its runs' trajectories (current estimator)",
        description=__doc__.split("\n\n")[2],
    )
    rec.add_argument("data_dir", metavar="DATA_DIR", help="the service's data folder")
    rec.add_argument(
        "--like",
        type=Path,
        required=True,
        metavar="CSV",
        help="a records CSV of the sweeps (its header names their jobs)",
    )
    rec.add_argument("--out", type=Path, required=True, metavar="CSV", help="records to write")
    rec.add_argument(
        "--cap",
        type=float,
        help="the records the runs would have had capped at this t (default: as they ran)",
    )
    rec.set_defaults(func=_campaign_records)

    fit = sub.add_parser(
        "fit-law",
        help="fit floclab's law from a records CSV (or a fit-law job on the service)",
    )
    remote(fit)
    fit.add_argument("records", nargs="?", metavar="RECORDS.csv", help="per-run records")
    fit.add_argument("--job", action="append", help="sweep/simulate job id(s) on the service")
    fit.add_argument("--id", default=FLOCLAB_LAW_ID, help="law id (default %(default)s)")
    fit.add_argument("--name", help="law name")
    fit.add_argument("--n-boot", type=int, default=1000, help="bootstrap resamples")
    fit.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    fit.add_argument("--out", type=Path, help="write the law JSON here (default stdout)")
    fit.add_argument(
        "--shipped",
        type=Path,
        metavar="DIR",
        help=f"write the shipped files into DIR: {shipped.LAW}, {shipped.COMPARISON}, {shipped.CALIBRATIONS}",
    )
    fit.add_argument(
        "--oat",
        type=Path,
        metavar="CSV",
        help="one-at-a-time records: fitted with the campaign's, and checked (paper case, "
        "exponents)",
    )
    fit.add_argument(
        "--validate",
        action="store_true",
        help="add the cross-validated figures (engine.laws.validation) to the law document "
        "(always with --shipped)",
    )
    fit.set_defaults(func=_fit_law)
