"""The HTML report in a real headless browser, against a real server with real workers.

A ``floclab serve`` subprocess on a free loopback port runs a small
simulation, a two-particle run, a small sweep and a law fit on it; then
Debian's Chromium (driven through chromedriver by Selenium) opens every
report page and the test asserts what a reader would notice: the page
loads without console errors, every image renders (``naturalWidth > 0``),
and every link on the page answers 200. ``.ci/run`` installs chromium and
chromium-driver when they are missing, so their absence is a failure here,
not a skip.
"""

from __future__ import annotations

import hashlib
import json
import time
from urllib.parse import urljoin, urlparse

import httpx
import pytest
from floclab.service.cli.client import Client

from tests.service.test_e2e import FIRST_JOB_TIMEOUT, JOB_TIMEOUT, Server

pytestmark = [
    pytest.mark.slow,
    pytest.mark.needs_tool(
        "chromium", "chromedriver", install="apt-get install -y chromium chromium-driver"
    ),
]

CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"
#: a name for the loopback that is not "localhost" (the browser maps it), as a
#: lab server's would be: Swagger UI treats localhost pages differently
LAB_HOST = "floclab.test"


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("report")
    srv = Server(tmp / "data", tmp / "server.log").start()
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def jobs(server):
    """Finished jobs of each kind the report draws: run, two-particle run, sweep, law fit."""
    with Client(server.url, timeout=30) as client:
        run = client.submit("simulate", {"N": 16, "t_end": 12.0, "seed": 3})
        binary = client.submit("simulate", {"kind": "binary", "Co": 5e-3, "t_end": 2.0})
        sweep = client.submit(
            "sweep",
            {"base": {"N": 12, "t_end": 8.0}, "grid": {"Co": [5e-4, 3e-3]}, "n_seeds": 2},
        )
        for job, timeout in ((run, FIRST_JOB_TIMEOUT), (binary, JOB_TIMEOUT), (sweep, JOB_TIMEOUT)):
            assert client.wait(job["jobID"], timeout=timeout)["status"] == "successful"
        fit = client.submit("fit-law", {"job_ids": [sweep["jobID"]], "options": {"n_boot": 20}})
        assert client.wait(fit["jobID"], timeout=JOB_TIMEOUT)["status"] == "successful"
    return {
        "run": run["jobID"],
        "binary": binary["jobID"],
        "sweep": sweep["jobID"],
        "fit": fit["jobID"],
    }


@pytest.fixture(scope="module")
def browser():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        # no host resolves but the loopback and LAB_HOST (the server under a lab
        # server's name): a page that needs the internet shows it
        f"--host-resolver-rules=MAP {LAB_HOST} 127.0.0.1, MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
    ):
        options.add_argument(flag)
    # performance: the DevTools network events, every request a page made
    options.set_capability("goog:loggingPrefs", {"browser": "ALL", "performance": "ALL"})
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    driver.set_page_load_timeout(60)
    yield driver
    driver.quit()


def _load(browser, url: str, ready: str = "true", timeout: float = 30.0) -> None:
    """Open ``url`` and wait, bounded, until the document has loaded and the script
    ``ready`` (an expression) is true; on a timeout, fail with what the browser shows.

    ``get`` alone waited for the load event in every local run, but once in a CI
    run (after a window resize) the next script found no table rows on the job
    index; the wait makes the test read the page it asked for, and the message says
    what the browser held if it never arrives (an error page, another URL).
    """
    from selenium.common.exceptions import TimeoutException
    from selenium.webdriver.support.ui import WebDriverWait

    browser.get(url)
    condition = f"return document.readyState === 'complete' && Boolean({ready})"
    try:
        WebDriverWait(browser, timeout, poll_frequency=0.1).until(
            lambda b: b.execute_script(condition)
        )
    except TimeoutException:
        text = browser.execute_script("return document.body ? document.body.innerText : ''")
        pytest.fail(
            f"{url}: not ready after {timeout} s ({ready}); the browser shows "
            f"{browser.current_url!r}, title {browser.title!r}: {text[:500]!r}"
        )


def _check_page(browser, base: str, path: str) -> dict:
    """Open ``path``; assert no console error, every image rendered, every link 200."""
    _load(browser, base + path)
    errors = [e for e in browser.get_log("browser") if e["level"] == "SEVERE"]
    assert not errors, f"{path}: console errors {errors}"
    images = browser.execute_script(
        "return Array.from(document.images).map(i => [i.src, i.complete, i.naturalWidth])"
    )
    for src, complete, width in images:
        assert complete and width > 0, f"{path}: image {src} did not render"
    links = browser.execute_script(
        "return Array.from(document.querySelectorAll('a[href]')).map(a => a.href)"
    )
    with httpx.Client(timeout=60) as http:
        for href in links:
            url = urljoin(base + path, href)
            assert urlparse(url).hostname == "127.0.0.1", f"{path}: link off the server {url}"
            status = http.get(url).status_code
            assert status == 200, f"{path}: link {url} answered {status}"
    title = browser.title
    return {"images": len(images), "links": len(links), "title": title, "html": browser.page_source}


def _table_cells(browser, heading: str) -> list[list[str]]:
    """The text of each body row's cells of the first table after the heading."""
    return browser.execute_script(
        """const h = Array.from(document.querySelectorAll('h2'))
                          .find(e => e.textContent.trim() === arguments[0]);
           let t = h; while (t && t.tagName !== 'TABLE') t = t.nextElementSibling;
           return Array.from(t.querySelectorAll('tr')).slice(1)
                  .map(r => Array.from(r.children).map(c => c.textContent.trim()));""",
        heading,
    )


def test_job_index_lists_every_job_with_status(server, jobs, browser):
    page = _check_page(browser, server.url, "/report")
    for job_id in jobs.values():
        assert job_id[:8] in page["html"]
    assert "successful" in page["html"]


def test_run_page_shows_fit_and_size_distribution(server, jobs, browser):
    page = _check_page(browser, server.url, f"/report/jobs/{jobs['run']}")
    assert page["images"] == 2  # N_f(t) with its fit, the size distribution
    assert "N_f,min" in page["html"]


def test_run_page_shows_the_scene_as_the_engine_ran_it(server, jobs, browser):
    from floclab.engine.dem.scene import Scene

    _load(
        browser, f"{server.url}/report/jobs/{jobs['run']}", "document.querySelector('table.scene')"
    )
    rows = browser.execute_script(
        "return Array.from(document.querySelectorAll('table.scene tr'))"
        ".slice(1).map(r => Array.from(r.children).map(c => c.textContent.trim()))"
    )
    table = {name: (value, origin) for name, value, origin in rows}
    scene = Scene(N=16, t_end=12.0, seed=3)  # the run's inputs (the jobs fixture)
    assert table["N"] == ("16", "given")
    assert table["T_c"] == (f"{scene.contact_time:.6g}", "default for this scene")
    assert table["dt"] == (f"{scene.time_step:.6g}", "default for this scene")
    assert table["time steps"] == (str(scene.n_steps), "done")
    assert not [name for name, (value, _) in table.items() if value in ("None", "", "–")]


def test_job_index_rows_keep_progress_and_time_on_one_line(server, jobs, browser):
    # a narrow window is where a table squeezes its cells into several lines
    browser.set_window_size(900, 800)
    try:
        _load(browser, f"{server.url}/report", "document.querySelectorAll('tr').length > 1")
        lines = browser.execute_script(
            """return Array.from(document.querySelectorAll('tr')).slice(1).map(row => {
                 const cells = row.children;
                 return [3, 4].map(k => {
                   const range = document.createRange();
                   range.selectNodeContents(cells[k]);
                   return new Set(Array.from(range.getClientRects())
                                  .map(r => Math.round(r.bottom))).size;
                 });
               })"""
        )
    finally:
        browser.set_window_size(1280, 1024)
    assert lines and all(n == [1, 1] for n in lines), lines


def test_binary_run_page_shows_gap_and_forces(server, jobs, browser):
    page = _check_page(browser, server.url, f"/report/jobs/{jobs['binary']}")
    html = page["html"]
    # the two-particle figure first; the ensemble fit after it, said to be one
    assert html.index("Gap and forces") < html.index("<h2>Fits")
    assert "only dates that step" in html
    assert page["images"] >= 1


def test_sweep_page_has_figures_table_and_law(server, jobs, browser):
    page = _check_page(browser, server.url, f"/report/jobs/{jobs['sweep']}")
    # Fig. 4 maps, law deviation, exponents, calibration
    assert page["images"] == 4
    assert jobs["fit"][:8] in page["html"]  # the refit of this sweep is linked
    assert page["html"].count("<tr>") >= 3  # header + the two parameter sets
    cells = [c for row in _table_cells(browser, "Parameter sets") for c in row]
    assert cells and not [c for c in cells if "± –" in c or "– ±" in c], cells  # no empty spreads


def test_law_page_shows_exponents_beside_the_paper(server, jobs, browser):
    page = _check_page(browser, server.url, f"/report/jobs/{jobs['fit']}")
    assert "Exponents beside the paper" in page["html"]
    assert page["images"] == 2


def test_landing_page_links_the_report(server):
    with Client(server.url) as client:
        links = client.get("/")["links"]
    assert any(link["href"] == "/report" and link["type"] == "text/html" for link in links)


def test_unknown_figure_is_a_404_naming_the_figures(server, jobs):
    response = httpx.get(f"{server.url}/report/jobs/{jobs['run']}/figures/nope.png")
    assert response.status_code == 404
    assert "binary" in response.json()["detail"]


def _index_ids(html_text: str) -> list[str]:
    """Job ids of the rows of a report index page (first column links)."""
    import re

    return re.findall(r'<td class="job"><a href="/report/jobs/([0-9a-f-]{36})">', html_text)


def test_index_pages_by_cursor_without_repeats_or_gaps(server, jobs):
    with httpx.Client(base_url=server.url, timeout=30) as http:
        total = http.get("/jobs", params={"limit": 1}).json()["numberMatched"]
        seen, url = [], "/report?limit=2"
        for _ in range(total):  # bounded: one page per job at most
            page = http.get(url)
            assert page.status_code == 200
            seen += _index_ids(page.text)
            older = [h for h in _hrefs(page.text) if "cursor=" in h]
            if not older:
                break
            url = older[0].replace("&amp;", "&")
    assert len(seen) == total and len(set(seen)) == total


def _hrefs(html_text: str) -> list[str]:
    import re

    return re.findall(r'href="([^"]+)"', html_text)


def test_index_of_one_sweep_lists_its_runs_only(server, jobs):
    with httpx.Client(base_url=server.url, timeout=30) as http:
        page = http.get("/report", params={"parent": jobs["sweep"]}).text
        children = http.get("/jobs", params={"parent": jobs["sweep"]}).json()["jobs"]
    assert sorted(_index_ids(page)) == sorted(c["jobID"] for c in children)
    assert len(children) == 4


def test_a_browser_asking_for_the_job_list_is_sent_to_the_report_index(server, jobs):
    with httpx.Client(base_url=server.url, timeout=30) as http:
        answer = http.get("/jobs?processID=sweep", headers={"Accept": "text/html"})
        assert answer.status_code == 303
        assert answer.headers["location"] == "/report?process=sweep"
        page = http.get(answer.headers["location"]).text
        assert http.get("/jobs", headers={"Accept": "application/json"}).status_code == 200
    assert _index_ids(page) == [jobs["sweep"]]


def test_a_law_fits_calibration_figure_has_its_own_law(server, jobs):
    """The laboratory comparison of a fit-law page (and of its sweep's page) adds the
    law it is about, calibrated on the series, to the stored defaults (read here
    from the server's own SQLite file)."""
    from floclab.service.store.jobs import JobStore
    from floclab.service.web.report import data

    store = JobStore(f"sqlite:///{server.data_dir / 'floclab.sqlite'}")
    try:
        for job_id, label in (
            (jobs["fit"], "this fit's law"),
            (jobs["sweep"], "this sweep's refit"),
        ):
            results = data.calibrated_laws(store, store.get(job_id))
            labels = [r["label"] for r in results]
            assert labels == [name for _, name in data.LAB_CALIBRATIONS] + [label]
            own = results[-1]
            assert own["model"] == "paper" and own["success"], own["message"]
            assert own["law"] not in ("paper", "floclab")  # the refit, not a default
    finally:
        store.close()


def test_a_refit_after_the_page_was_seen_redraws_the_sweeps_law_figures(server, jobs):
    """A finished sweep's figures are cached, but its law figures show its newest refit:
    a fit-law run after they were first drawn draws them again (runs last here: it
    adds a refit)."""
    base = f"{server.url}/report/jobs/{jobs['sweep']}/figures"
    names = ("deviation", "exponents", "calibration", "equilibrium")

    def digests(http):
        return {name: hashlib.sha256(http.get(f"{base}/{name}.png").content).hexdigest()
                for name in names}  # fmt: skip

    with httpx.Client(timeout=60) as http:
        before = digests(http)
        assert digests(http) == before  # cached, or drawn the same
        with Client(server.url, timeout=30) as client:
            fit = client.submit("fit-law", {"job_ids": [jobs["sweep"]], "options": {"n_boot": 10}})
            assert client.wait(fit["jobID"], timeout=JOB_TIMEOUT)["status"] == "successful"
        after = digests(http)
        page = http.get(f"{server.url}/report/jobs/{jobs['sweep']}").text
    assert fit["jobID"][:8] in page
    # the deviation figure names the law it draws (its id: the new refit's)
    assert after["deviation"] != before["deviation"]
    # (the exponents figure may legitimately stay the same: floclab's law resamples design
    # points, and over this sweep's two points every resample gives the full fit's Co
    # exponent, so 10 and 20 resamples draw the same bars; the files of the earlier refit
    # being replaced, below, is what shows the redraw)
    assert after["equilibrium"] == before["equilibrium"]  # the runs did not change
    # the store's query for a sweep's refits (json_each over the fit's job_ids) finds
    # both, newest first, as filtering every fit-law job by hand does
    from floclab.service.store.jobs import JobStore
    from floclab.service.web.report import data

    store = JobStore(f"sqlite:///{server.data_dir / 'floclab.sqlite'}")
    try:
        fits = data.fit_law_jobs(store, jobs["sweep"])
        every, _ = store.list_jobs(status="successful", process="fit-law", limit=1000)
    finally:
        store.close()
    assert [j.id for j in fits] == [fit["jobID"], jobs["fit"]]
    assert [j.id for j in fits] == [j.id for j in every if jobs["sweep"] in j.inputs["job_ids"]]
    # the figures drawn from the earlier refit are gone, not kept beside the new ones
    plots = [p.name for p in server.data_dir.rglob("report-*.png") if jobs["sweep"] in str(p)]
    assert sorted(name.split("-")[1] for name in plots) == sorted(names), plots


def test_a_stale_link_shows_a_page_that_says_so(server, browser):
    _load(
        browser,
        f"{server.url}/report/jobs/0000dead-0000-0000-0000-000000000000",
        "document.querySelector('h1')",
    )
    assert browser.title == "floclab: No such job"
    heading = browser.execute_script("return document.querySelector('h1').textContent")
    assert heading == "404 No such job"
    links = browser.execute_script(
        "return Array.from(document.querySelectorAll('a[href]')).map(a => a.href)"
    )
    with httpx.Client(timeout=60) as http:
        answers = {url: http.get(url) for url in links}
    as_json = [r for url, r in answers.items() if "f=json" in url]
    assert len(as_json) == 1 and as_json[0].status_code == 404
    assert as_json[0].json()["title"] == "No such job"
    assert all(r.status_code == 200 for url, r in answers.items() if "f=json" not in url)


@pytest.fixture(scope="module")
def validation(server):
    """A finished validate job (the paper's law and Kuprenas et al.: seconds)."""
    with Client(server.url, timeout=30) as client:
        job = client.submit("validate", {"models": ["paper", "kuprenas"]})
        assert client.wait(job["jobID"], timeout=JOB_TIMEOUT)["status"] == "successful"
        return client.results(job["jobID"]) | {"jobID": job["jobID"]}


def test_validate_over_http_stores_a_calibration_predict_can_name(server, validation):
    res = validation
    assert res["compared"] and len(res["series"]) == 26
    loso = res["models"]["paper"]["schemes"]["loso"]["summary"]
    assert loso["n_series"] == len(res["compared"]) and 0 < loso["D50_median_abs_ln"] < 1
    cal_id = res["calibration_ids"]["paper"]
    with Client(server.url, timeout=30) as client:
        cal = client.get(f"/calibrations/{cal_id}")
        assert cal["model"] == "paper" and cal["law"] == "paper"
        pred = client.run_sync(
            "predict",
            {"calibration": cal_id, "physical": {"G": 35, "D_p": 7e-6, "c": 0.05, "rho_p": 2500}},
        )
    assert pred["calibration"] == cal_id
    assert pred["d_ln_D_eq_d_ln_G"]["value"] == pytest.approx(
        res["models"]["paper"]["implied_slopes"]["G"]["value"] * 2.5 / 2.0, rel=0.05
    )  # n_f 2.0 in predict against 2.5 in the validation; same law exponents


def test_validation_page_shows_errors_slopes_and_figures(server, validation, browser):
    browser.get_log("browser")  # drained: an earlier test's deliberate 404 is logged there
    page = _check_page(browser, server.url, f"/report/jobs/{validation['jobID']}")
    assert page["images"] == 3  # equilibria, percentiles, time series
    assert "the campaign's, sigma_N / n_f" in page["html"]  # the width it used
    rows = _table_cells(browser, "Held-out errors")
    loso = validation["models"]["paper"]["schemes"]["loso"]["summary"]
    row = next(r for r in rows if r[1] == "leave one series out")
    assert row[5] == f"{loso['D50_median_abs_ln']:.3g}"  # model, scheme, n, D05, D16, D50
    assert row[3] == f"{loso['D05_median_abs_ln']:.3g}"  # tks2018 reports D05
    verdict = _table_cells(browser, "The laws against the best classical model")
    # one row per calibration scheme and family, as the results' verdict
    assert [(r[1], r[2]) for r in verdict] == [
        (v["calibration"], v["family"]) for v in validation["verdict"]
    ] and len(verdict) == 9
    row = next(r for r in verdict if r[1] == "lab-paper" and r[2] == "sk2016")
    v = next(v for v in validation["verdict"] if v["calibration"] == "lab-paper"
             and v["family"] == "sk2016")  # fmt: skip
    assert row[3] == f"{v['law_D50_median_abs_ln']:.3g}" and row[4] == "kuprenas"
    slopes = _table_cells(browser, "Slopes: measured and implied")
    assert slopes[0][0] == "measured (95 %)" and slopes[0][1].startswith("-0.822")


def _requests(browser) -> tuple[list[tuple[str, str]], dict[str, str]]:
    """The requests made since the last call, from the DevTools network events:
    (id, URL) of each sent, and the reason of each the browser blocked itself."""
    sent, blocked = [], {}
    for entry in browser.get_log("performance"):
        message = json.loads(entry["message"])["message"]
        params = message.get("params", {})
        if message["method"] == "Network.requestWillBeSent":
            sent.append((params["requestId"], params["request"]["url"]))
        elif message["method"] == "Network.loadingFailed" and params.get("blockedReason"):
            blocked[params["requestId"]] = params["blockedReason"]
    return sent, blocked


@pytest.mark.parametrize(
    "path, rendered",
    [
        # Swagger UI has drawn the document: one block per operation
        ("/docs", "document.querySelectorAll('.swagger-ui .opblock').length > 10"),
        # ReDoc has drawn it: the operations in its side menu
        ("/redoc", "document.querySelectorAll('li[data-item-id]').length > 10"),
    ],
)
def test_api_documentation_pages_render_without_the_internet(server, browser, path, rendered):
    """/docs and /redoc load Swagger UI and ReDoc from the service itself (they came
    from a CDN: blank on a server without outside access). The browser reaches the
    server under a lab server's name and resolves no other host; the test reads
    every request the page made: none leaves the server."""
    lab = server.url.replace("127.0.0.1", LAB_HOST)
    browser.get_log("browser"), _requests(browser)  # an earlier page's
    _load(browser, lab + path, rendered)
    text = browser.execute_script("return document.body.innerText")
    assert "floclab" in text
    assert "/processes/simulate/execution" in text or "Execute simulate" in text
    time.sleep(1.0)  # ReDoc's side menu asks for its logo once it has been drawn
    sent, blocked = _requests(browser)
    assert any(url.endswith("/openapi.json") for _, url in sent), sent
    left = [
        url
        for request, url in sent
        if urlparse(url).scheme in ("http", "https")
        and urlparse(url).hostname != LAB_HOST
        and request not in blocked
    ]
    assert left == [], f"{path}: requests that left the server: {left}"
    # what the page's policy stopped (ReDoc's maker's logo, from its CDN) shows in
    # the console as a refusal; nothing else does
    refused = {url for request, url in sent if request in blocked}
    errors = [e["message"] for e in browser.get_log("browser") if e["level"] == "SEVERE"]
    assert all(any(url in error for url in refused) for error in errors), errors
    if path == "/docs":  # Swagger UI needs nothing from elsewhere
        assert refused == set(), refused
