"""The links of each resource, in one place (hrefs are root-relative)."""

from __future__ import annotations

from ..queue import JobRecord
from .models import JSON, REL_EXECUTE, REL_JOB_LIST, REL_RESULTS, Link
from .plots import PLOTS

#: processes whose successful jobs have a trajectory file and plots
TRAJECTORY_PROCESSES = frozenset({"simulate"})


def job_href(job_id: str) -> str:
    return f"/jobs/{job_id}"


def job_links(job: JobRecord) -> list[Link]:
    href = job_href(job.id)
    links = [
        Link(href=href, rel="self", type=JSON, title="status of this job"),
        Link(
            href=f"{href}/events",
            rel="monitor",
            type="text/event-stream",
            title="progress as Server-Sent Events",
        ),
        Link(
            href=f"/processes/{job.process}",
            rel="process",
            type=JSON,
            title=f"process {job.process}",
        ),
    ]
    if job.parent_id:
        links.append(
            Link(href=job_href(job.parent_id), rel="up", type=JSON, title="the sweep of this run")
        )
    if job.process == "sweep":
        links.append(
            Link(
                href=f"/jobs?parent={job.id}",
                rel="items",
                type=JSON,
                title="the runs of this sweep",
            )
        )
    if job.status == "successful":
        links.append(Link(href=f"{href}/results", rel=REL_RESULTS, type=JSON, title="results"))
        if job.process in TRAJECTORY_PROCESSES:
            links.append(
                Link(
                    href=f"{href}/trajectory",
                    rel="enclosure",
                    type="application/x-hdf5",
                    title="H5MD trajectory",
                )
            )
            links += [
                Link(href=f"{href}/plots/{name}.png", rel="preview", type="image/png", title=title)
                for name, title in PLOTS.items()
            ]
    return links


def process_links(process_id: str) -> list[Link]:
    href = f"/processes/{process_id}"
    return [
        Link(href=href, rel="self", type=JSON, title="process description"),
        Link(href=f"{href}/execution", rel=REL_EXECUTE, type=JSON, title="execute (POST)"),
        Link(
            href=f"/jobs?processID={process_id}",
            rel=REL_JOB_LIST,
            type=JSON,
            title="jobs of this process",
        ),
    ]
