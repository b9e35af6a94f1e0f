"""HTML for people: content negotiation and the server-rendered pages of the API.

A request gets HTML instead of JSON when it asks for it: ``?f=html``, or an
``Accept`` header that ranks ``text/html`` above ``application/json`` (what
a browser sends; ``curl`` and OWSLib send ``*/*`` or JSON and keep getting
JSON). ``?f=json`` forces JSON. :func:`wants_html` decides; the routes that
offer both call it:

* ``/`` - the landing page (:func:`landing_page`);
* ``/processes`` and ``/processes/{id}`` - the process list and one
  process's inputs and outputs (:func:`processes_page`, :func:`process_page`);
* ``/jobs/{id}`` and ``/jobs/{id}/results`` - the report's page of that job
  (:mod:`floclab.service.web.report`), which shows its status and results;
* every error (a problem document, :mod:`floclab.service.web.problems`) - the
  same status with a page that says what went wrong (:func:`problem_page`).

Templates live in ``templates/`` (package data) and extend the report's
``base.html`` (one look, one navigation bar): both folders are on one Jinja2
loader, so a report template can include these pages' pieces and the other
way round. Pages are plain server-rendered HTML, no script.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from fastapi import Request
from fastapi.responses import HTMLResponse
from fastapi.templating import Jinja2Templates

HTML_TYPE = "text/html"
HERE = Path(__file__).parent
REPORT_TEMPLATES = HERE.parent / "report" / "templates"

TEMPLATES = Jinja2Templates(directory=[str(HERE / "templates"), str(REPORT_TEMPLATES)])
TEMPLATES.env.filters["pretty"] = lambda x: json.dumps(x, indent=2, sort_keys=True, default=str)

#: OpenAPI entry for a route that also answers HTML
HTML_RESPONSE = {"text/html": {"schema": {"type": "string"}}}


def _ranks(accept: str) -> dict[str, float]:
    """Media range -> its q value, from an Accept header (malformed q counts as 0)."""
    ranks: dict[str, float] = {}
    for part in accept.split(","):
        fields = [f.strip() for f in part.split(";")]
        if not fields[0]:
            continue
        q = 1.0
        for param in fields[1:]:
            name, _, value = param.partition("=")
            if name.strip().lower() == "q":
                try:
                    q = float(value)
                except ValueError:
                    q = 0.0
        media = fields[0].lower()
        ranks[media] = max(q, ranks.get(media, 0.0))
    return ranks


def wants_html(request: Request) -> bool:
    """True when the request asks for HTML (``?f=html``, or Accept prefers text/html)."""
    f = request.query_params.get("f")
    if f is not None:
        return f.lower() == "html"
    return accepts_html(request.headers.get("accept", ""))


def accepts_html(accept: str) -> bool:
    """True when an Accept header prefers text/html (at least as much as JSON)."""
    ranks = _ranks(accept)
    html = ranks.get(HTML_TYPE, 0.0)
    return html > 0 and html >= ranks.get("application/json", 0.0)


def render(request: Request, template: str, **context: Any) -> HTMLResponse:
    return TEMPLATES.TemplateResponse(request, template, context)


def problem_page(
    request: Request, body: dict[str, Any], status: int, headers: dict
) -> HTMLResponse:
    """A problem document (floclab.service.web.problems) as a page, for a person's browser: the
    same status and headers, its title and detail (which lists the input errors),
    and the way back."""
    url = request.url.include_query_params(f="json")  # the same request, answered as JSON
    as_json = f"{url.path}?{url.query}"
    response = render(request, "problem.html", problem=body, as_json=as_json)
    response.status_code = status
    response.headers.update(headers)
    return response


def landing_page(request: Request, landing: Any) -> HTMLResponse:
    """The landing page document (title, description, links) as HTML."""
    return render(request, "landing.html", landing=landing.model_dump(mode="json"))


def processes_page(request: Request, processes: list[Any]) -> HTMLResponse:
    """The process list (ProcessSummary models) as HTML."""
    return render(
        request, "processes.html", processes=[p.model_dump(mode="json") for p in processes]
    )


def process_page(request: Request, description: Any) -> HTMLResponse:
    """One process description (inputs, outputs, execution) as HTML."""
    doc = description.model_dump(mode="json", by_alias=True)
    example = {
        name: spec.get("schema", {}).get("default")
        for name, spec in doc.get("inputs", {}).items()
        if spec.get("minOccurs", 0) > 0
    }
    return render(request, "process.html", process=doc, required_example=example)
