"""Flocculation laws: the paper's (always there) and those refitted by fit-law jobs."""

from __future__ import annotations

from fastapi import APIRouter

from .. import problems
from .deps import StoreDep
from .links import job_href
from .models import JSON, Law, LawList, LawSummary, Link

router = APIRouter(tags=["laws"])


def _links(law: dict) -> list[Link]:
    links = [Link(href=f"/laws/{law['id']}", rel="self", type=JSON, title=law["name"])]
    if law.get("source_job_id"):
        links.append(
            Link(href=job_href(law["source_job_id"]), rel="via", type=JSON, title="the fit-law job")
        )
    return links


def _summary(law: dict) -> LawSummary:
    return LawSummary(
        id=law["id"],
        name=law["name"],
        created=law["created"],
        sourceJobID=law.get("source_job_id"),
        links=_links(law),
    )


@router.get("/laws", response_model=LawList, summary="List the flocculation laws (oldest first)")
def list_laws(store: StoreDep) -> LawList:
    return LawList(
        laws=[_summary(law) for law in store.laws.list()],
        links=[Link(href="/laws", rel="self", type=JSON)],
    )


@router.get(
    "/laws/{law_id}",
    response_model=Law,
    summary="One law with its coefficients",
    responses={404: {"model": problems.ProblemDocument, "description": "no such law"}},
)
def get_law(law_id: str, store: StoreDep) -> Law:
    law = store.laws.get(law_id)
    if law is None:
        known = ", ".join(item["id"] for item in store.laws.list())
        raise problems.not_found(f"there is no law {law_id!r}; the laws are {known}")
    return Law(**_summary(law).model_dump(), law=law["body"])
