"""``floclab campaign-records``: a campaign's records again, from its runs' trajectories.

docs/analysis.md "Records from the trajectories". The sweeps a records CSV
came from (its ``campaign_job`` or ``oat_jobs`` header) are read from the
service's job database in the data folder; each successful child's H5MD file
is summarized again with the current estimator (engine.campaign.rerecord: the
service's summarize + record_of, nothing re-run), in the order the service's
records list them; ``--cap T`` gives the records the campaign would have had
with its runs capped at T. (Its own module: service.cli.campaign is long.)
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

#: the one-at-a-time sweeps in the order --reproduce exports them (oat_requests)
OAT_ORDER = ("St", "Co", "D", "rho_s", "W", "phi")


def campaign_records(
    data_dir: Path, like: Path, *, t_cap: float | None = None, command: str
) -> tuple[list[dict], dict[str, str]]:
    """The records of the sweeps behind ``like`` recomputed from ``data_dir``'s trajectories.

    The sweeps are named by ``like``'s header (``campaign_job``, or
    ``oat_jobs`` in the order --reproduce exports them); their successful
    children with a fitted summary are re-summarized from their H5MD files in
    submission order, as the service's records would list them
    (service.store.sweeps.sweep_records). Returns the records and the header.
    """
    from floclab.engine.campaign.design import provenance, read_records_csv
    from floclab.engine.campaign.rerecord import record_from_trajectory
    from floclab.service.store import files
    from floclab.service.store.jobs import JobStore

    _, old = read_records_csv(like)
    if "campaign_job" in old:
        jobs = [old["campaign_job"]]
    elif "oat_jobs" in old:
        named = json.loads(old["oat_jobs"])
        jobs = [named[k] for k in OAT_ORDER if k in named]
        jobs += [v for k, v in sorted(named.items()) if k not in OAT_ORDER]
    else:
        raise SystemExit(f"{like}: its header names no campaign_job or oat_jobs")
    database = Path(data_dir).resolve() / "floclab.sqlite"
    if not database.is_file():
        raise SystemExit(f"{database}: no job database in the data folder")
    store = JobStore(f"sqlite:///{database}")
    records: list[dict] = []
    failed = 0
    try:
        for job in jobs:
            for child in store.children(job):
                if child.status != "successful":
                    failed += child.status == "failed"
                    continue
                if "record" not in ((child.outputs or {}).get("summary") or {}):
                    continue
                path = files.trajectory_path(data_dir, child.id)
                records.append(record_from_trajectory(path, job_id=child.id, t_cap=t_cap))
    finally:
        store.close()
    header = provenance(command)
    for key in ("campaign_job", "oat_jobs"):
        if key in old:
            header[key] = old[key]
    if "request" in old:
        request = json.loads(old["request"])
        if t_cap is not None and "settle" in request.get("base", {}):
            request["base"]["settle"]["t_max"] = float(t_cap)
        header["request"] = json.dumps(request, sort_keys=True)
    header["runs"] = f"{len(records)} records; {failed} failed"
    header["records_from"] = (
        f"trajectories of {Path(data_dir).resolve()} re-summarized (engine.campaign.rerecord)"
        + ("" if t_cap is None else f", runs truncated at the cap t = {t_cap:g}")
    )
    return records, header


def main(args: argparse.Namespace) -> int:
    from floclab.engine.campaign.design import write_records_csv

    command = "floclab " + " ".join(sys.argv[1:]) if sys.argv[1:] else "floclab campaign-records"
    records, header = campaign_records(
        Path(args.data_dir), Path(args.like), t_cap=args.cap, command=command
    )
    write_records_csv(args.out, records, header=header)
    print(f"records: {args.out} ({header['runs']})", file=sys.stderr)
    return 0
