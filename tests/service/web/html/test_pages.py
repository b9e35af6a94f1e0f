"""HTML for a browser: content negotiation, the API's pages and errors as pages.

In-process (TestClient, ``workers=0``, the fixtures of
tests/service/web/api/test_api.py): :func:`floclab.service.web.html.wants_html`
on the headers browsers and programs send, the landing and process pages, and
an error shown as a page with the same status while programs keep the problem
document.
"""

from __future__ import annotations

import re

import pytest
from floclab.service.processes import PROCESSES
from floclab.service.web.html import wants_html
from markupsafe import escape
from starlette.requests import Request

from tests.service.web.api.test_api import assert_problem, client, settings

__all__ = ["client", "settings"]  # fixtures imported from test_api

BROWSER = "text/html,application/xhtml+xml,application/xml;q=0.9,image/avif,*/*;q=0.8"


def request(accept: str | None = None, query: str = "") -> Request:
    headers = [(b"accept", accept.encode())] if accept is not None else []
    return Request({"type": "http", "headers": headers, "query_string": query.encode()})


@pytest.mark.parametrize(
    ("accept", "query", "html"),
    [
        (BROWSER, "", True),
        ("text/html", "", True),
        (None, "", False),
        ("*/*", "", False),
        ("application/json", "", False),
        ("application/json, text/html;q=0.5", "", False),
        ("text/html;q=0.9, application/json;q=0.9", "", True),
        ("text/html;q=bad", "", False),
        (None, "f=html", True),
        (BROWSER, "f=json", False),
    ],
)
def test_html_negotiation(accept, query, html):
    assert wants_html(request(accept, query)) is html


def test_html_pages_for_a_browser(client):
    for path, marker in (
        ("/", "<h1>floclab</h1>"),
        ("/processes", "<h1>Processes</h1>"),
        ("/processes/simulate", "<code>trajectory</code>"),
    ):
        r = client.get(path, headers={"Accept": BROWSER})
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/html"), path
        assert marker in r.text, path
        assert client.get(path + "?f=html").text == r.text
        assert client.get(path).headers["content-type"].startswith("application/json")
    page = client.get("/processes?f=html").text
    for process_id in PROCESSES:
        assert f'href="/processes/{process_id}"' in page


@pytest.mark.parametrize(
    ("path", "status", "says"),
    [
        ("/jobs/no-such-id", 404, "there is no job 'no-such-id'"),
        ("/report/jobs/no-such-id", 404, "there is no job 'no-such-id'"),
        ("/jobs?limit=abc", 422, "query.limit"),
        ("/processes/no-such-process", 404, "no-such-process"),
    ],
)
def test_a_browser_gets_an_error_as_a_page_with_the_same_status(client, path, status, says):
    page = client.get(path, headers={"Accept": BROWSER})
    assert page.status_code == status
    assert page.headers["content-type"].startswith("text/html")
    document = assert_problem(client.get(path), status)  # a program still gets the document
    assert f"<h1>{status} {document['title']}</h1>" in page.text
    assert str(escape(says)) in page.text and says in document["detail"]
    # the page's own link to the JSON answer (the same request, f=json) gives the document
    (link,) = re.findall(r'<a href="([^"]*)">with <code>f=json</code></a>', page.text)
    link = link.replace("&amp;", "&")
    assert assert_problem(client.get(link, headers={"Accept": BROWSER}), status) == document
    assert 'href="/report"' in page.text


def test_errors_stay_documents_for_programs_and_for_posts(client):
    # curl and OWSLib send */*; a form post from a page is not a link to show
    assert_problem(client.get("/jobs/no-such-id", headers={"Accept": "*/*"}), 404)
    assert_problem(client.get("/jobs/no-such-id?f=json", headers={"Accept": BROWSER}), 404)
    r = client.post(
        "/processes/simulate/execution",
        headers={"Accept": BROWSER, "Content-Type": "application/json"},
        content=b'{"inputs": {"N": -1}}',
    )
    assert_problem(r, 422)
