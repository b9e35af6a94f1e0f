"""The lean execution path answers exactly as the execution route does.

:class:`~floclab.service.web.api.lean_execution.LeanExecution` answers a plain
synchronous predict and a plain submission before FastAPI routes them.
Every request here goes to two apps of the same settings: the app as
served, and the same app without that middleware (the execution route
alone). Status, headers (in order) and body must be the same bytes (a
queued job's id and times masked), and both must hold as many jobs
afterwards, for generated requests well-formed or not: extra fields, wrong
types, out-of-range and non-finite numbers, unparseable bodies, ``outputs``
selections, stored-law references, scenes over the limits, other
processes, Prefer and Idempotency-Key headers, with the write token on and
off and a body limit smaller than some bodies. A spy records which
requests the lean path answered itself, so that a test where it never did
(or always did) fails.
"""

from __future__ import annotations

import asyncio
import json
import re
import warnings
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

with warnings.catch_warnings():
    warnings.simplefilter("ignore")  # starlette's note about httpx2
    from fastapi.testclient import TestClient

from floclab.service.settings import Settings
from floclab.service.web.api.lean_execution import LeanExecution
from floclab.service.web.app import create_app

PATH = "/processes/predict/execution"
SUBMIT = "/processes/simulate/execution"
TOKEN = "s3cret"
README = {
    "inputs": {
        "physical": {"G": 35, "D_p": 7e-6, "c": 0.05, "rho_p": 2500},
        "n_f": 2.5,
        "t": [0, 600, 3600],
    }
}


def _settings(root: Path, **overrides) -> Settings:
    return Settings(data_dir=root / "data", workers=0, **overrides)


class Pair:
    """The app with its lean path and without, on the same settings."""

    def __init__(self, root: Path, **overrides: Any):
        self.lean = TestClient(create_app(_settings(root / "lean", **overrides)))
        self.full = TestClient(create_app(_settings(root / "full", **overrides), lean_path=False))

    def __enter__(self) -> Pair:
        self.lean.__enter__()
        self.full.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self.lean.__exit__(*exc)
        self.full.__exit__(*exc)

    def both(self, content: bytes, headers: dict[str, str], path: str = PATH):
        lean, full = (
            client.post(path, content=content, headers=headers) for client in (self.lean, self.full)
        )
        assert _bytes(lean) == _bytes(full)
        assert _jobs(self.lean) == _jobs(self.full)  # one job per 201, none otherwise
        return lean


def _jobs(client) -> int:
    return client.app.state.store.page(limit=0).total


#: what differs between two queued jobs (a predict with Prefer: respond-async)
JOB_ID = re.compile(rb"[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}")
STAMP = re.compile(rb"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d(\.\d+)?Z")


def _bytes(response) -> tuple[int, list[tuple[bytes, bytes]], bytes]:
    """Status, headers in order and body; a job's id and times masked."""
    raw = [(k, JOB_ID.sub(b"<id>", v)) for k, v in response.headers.raw]
    return response.status_code, raw, STAMP.sub(b"<t>", JOB_ID.sub(b"<id>", response.content))


@pytest.fixture(scope="module")
def open_pair(tmp_path_factory):
    with Pair(tmp_path_factory.mktemp("open"), max_particles=50) as pair:
        yield pair


@pytest.fixture(scope="module")
def guarded_pair(tmp_path_factory):
    # a write token, and an upload limit that some generated bodies cross
    with Pair(tmp_path_factory.mktemp("guarded"), api_token=TOKEN, max_upload_bytes=300) as pair:
        yield pair


@pytest.fixture
def answered(monkeypatch):
    """For each execution request, whether the lean path answered it itself (True)
    or handed it to the app (False)."""
    seen: list[bool] = []
    call = LeanExecution.__call__

    async def spy(self, scope, receive, send):
        inner, handed = self.app, False

        async def app(*args):
            nonlocal handed
            handed = True
            await inner(*args)

        self.app = app  # TestClient sends one request at a time
        try:
            await call(self, scope, receive, send)
        finally:
            self.app = inner
        if scope["type"] == "http" and scope["path"].endswith("/execution"):
            seen.append(not handed)

    monkeypatch.setattr(LeanExecution, "__call__", spy)
    return seen


# --------------------------------------------------------------- strategies
finite = st.floats(allow_nan=False, allow_infinity=False)
number = st.one_of(
    finite,
    st.integers(-(10**6), 10**6),
    st.sampled_from([0, -1, 1e-30, 1e30, 1e400, 7e-6, 35, 2500, 0.05, 2.5]),
    st.floats(),  # NaN and Infinity, which json.dumps writes as bare tokens
)
odd = st.one_of(st.none(), st.booleans(), st.text(max_size=5), st.just([]), st.just({}))
value = st.one_of(number, number, number, odd)

plausible_physical = st.fixed_dictionaries(
    {"G": st.floats(1, 500), "D_p": st.floats(1e-6, 5e-5), "c": st.floats(1e-3, 1)},
    optional={"rho_p": st.floats(1100, 3000), "W": st.floats(0, 1), "mu": st.floats(5e-4, 2e-3)},
)
dimensionless = st.fixed_dictionaries(
    {
        "St": st.floats(1e-3, 10),
        "Co": st.floats(1e-5, 0.1),
        "D": st.floats(0.01, 0.2),
        "phi": st.floats(1e-3, 0.2),
        "rho_s": st.floats(1, 3),
    },
    optional={"W": st.floats(0, 1), "N": st.floats(1, 1e4)},
)
#: what a field of a request may become: anything from valid to absurd
WILD_PHYSICAL = ("G", "D_p", "c", "rho_p", "rho_f", "mu", "A_H", "W", "g", "extra")
WILD_INPUTS = {
    "physical": odd,
    "dimensionless": st.one_of(dimensionless, odd),
    "n_f": value,
    "t": st.one_of(st.lists(number, max_size=4), odd),
    "n_t": st.one_of(st.integers(0, 300), value),
    "law": st.sampled_from([None, "paper", "floclab", "no-such-law", "", 1]),
    "calibration": st.sampled_from([None, "none", "lab-paper", "lab-floclab", "nope"]),
    "a1": value,
    "a2": value,
    "D_0": value,
    "c_to_phi": st.sampled_from(["volume", "spacing", "mass", 1]),
    "unknown": value,
}


@st.composite
def inputs(draw) -> dict[str, Any]:
    """A valid prediction (physical or dimensionless), then up to three fields changed."""
    if draw(st.integers(0, 3)):
        request: dict[str, Any] = {"physical": draw(plausible_physical)}
    else:
        request = {"dimensionless": draw(dimensionless)}
    request["n_f"] = draw(st.floats(1, 3))
    if draw(st.booleans()):
        request["t"] = draw(st.lists(st.floats(0, 1e5), min_size=1, max_size=8))
    else:
        request["n_t"] = draw(st.integers(2, 30))
    for _ in range(draw(st.sampled_from([0, 0, 0, 1, 1, 2, 3]))):
        field = draw(st.sampled_from([*WILD_INPUTS, "physical."]))
        if field == "physical." and isinstance(request.get("physical"), dict):
            request["physical"][draw(st.sampled_from(WILD_PHYSICAL))] = draw(value)
        elif field in WILD_INPUTS:
            request[field] = draw(WILD_INPUTS[field])
        if draw(st.integers(0, 5)) == 0:
            request.pop(draw(st.sampled_from(sorted(request) or ["t"])), None)
    return request


#: an ``outputs`` selection (values are ignored): declared ids, or not
selection = st.dictionaries(
    st.sampled_from(["law", "D_f_um", "t_s", "warnings", "N_max", "D_f", "D_f_eq"]),
    st.just({}),
    min_size=1,
    max_size=3,
)
outputs = st.one_of(
    selection,
    selection,
    st.dictionaries(st.sampled_from(["law", "no-such"]), st.just({}), max_size=2),
    odd,
)


def _sometimes(draw, members: dict[str, st.SearchStrategy]) -> dict[str, Any]:
    """Each of ``members`` drawn in about one request of six."""
    return {k: draw(v) for k, v in members.items() if draw(st.integers(0, 5)) == 0}


@st.composite
def document(draw) -> dict[str, Any]:
    members = {
        "outputs": outputs,
        "response": st.sampled_from(["raw", "document", "other", None]),
        "subscriber": st.one_of(st.just({"successUri": "http://x"}), odd),
        "extra": value,
    }
    request = draw(inputs()) if draw(st.integers(0, 8)) else draw(odd)
    return {"inputs": request, **_sometimes(draw, members)}


@st.composite
def bodies(draw) -> bytes:
    text = json.dumps(draw(document()))  # NaN and Infinity as bare tokens: not JSON
    mutation = draw(
        st.sampled_from(["none"] * 30 + ["truncate", "latin1", "deep", "huge-int", "empty", "bom"])
    )
    if mutation == "truncate":
        text = text[: draw(st.integers(0, len(text)))]
    elif mutation == "deep":
        text = text[:-1] + ', "subscriber": ' + "[" * 40 + "]" * 40 + "}"
    elif mutation == "huge-int":
        text = text[:-1] + ', "subscriber": {"n": ' + "9" * 50 + "}}"
    elif mutation == "empty":
        text = draw(st.sampled_from(["", "  ", "null", "[]", "{}"]))
    raw = text.encode()
    if mutation == "latin1":
        raw = raw.replace(b"}", b"\xe9}", 1)
    elif mutation == "bom":
        raw = b"\xef\xbb\xbf" + raw
    return raw


@st.composite
def headers(draw) -> dict[str, str]:
    members = {
        "Prefer": st.sampled_from(
            ["respond-sync", "respond-async", "RESPOND-SYNC", "respond-sync, respond-async", ""]
        ),
        "Idempotency-Key": st.sampled_from(["k1", "x" * 300]),
        "Content-Type": st.sampled_from(["application/json", "text/plain", "application/json; x"]),
    }
    out = _sometimes(draw, members)
    # the token (the guarded app's), mostly right
    authorization = [f"Bearer {TOKEN}"] * 6 + [f"bearer  {TOKEN} ", "Bearer wrong", "Basic a", ""]
    if draw(st.integers(0, 5)):
        out["Authorization"] = draw(st.sampled_from(authorization))
    return out


@st.composite
def scenes(draw) -> Any:
    """A small valid scene, then up to two fields changed (to anything)."""
    if draw(st.booleans()):
        scene: dict[str, Any] = {"kind": "binary", "t_end": draw(st.floats(0.01, 1))}
    else:
        scene = {"N": draw(st.integers(1, 60)), "t_end": draw(st.floats(0.1, 5))}
    if draw(st.booleans()):
        scene["seed"] = draw(st.integers(0, 2**63))
    fields = ["N", "phi", "D", "St", "Co", "Lx", "T_c", "substeps", "dt", "kind", "nope"]
    for _ in range(draw(st.sampled_from([0, 0, 1, 2]))):
        scene[draw(st.sampled_from(fields))] = draw(value)
    return scene if draw(st.integers(0, 8)) else draw(odd)


@st.composite
def submissions(draw) -> bytes:
    members = {"outputs": outputs, "response": st.sampled_from(["raw", "x"]), "extra": value}
    text = json.dumps({"inputs": draw(scenes()), **_sometimes(draw, members)})
    if draw(st.integers(0, 15)) == 0:
        text = text[: draw(st.integers(0, len(text)))]
    return text.encode()


HYPOTHESIS = settings(
    max_examples=300,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


# -------------------------------------------------------------------- tests
def test_the_readme_example_is_answered_by_the_lean_path(open_pair, answered):
    for prefer in ({}, {"Prefer": "respond-sync"}):
        r = open_pair.both(
            json.dumps(README).encode(), {"Content-Type": "application/json", **prefer}
        )
        assert r.status_code == 200 and r.json()["D_f_um"][0] == pytest.approx(7.0)
    assert r.headers["preference-applied"] == "respond-sync"
    assert answered == [True, True]


def test_what_the_lean_path_hands_on(open_pair, guarded_pair, answered):
    body = json.dumps(README).encode()
    open_pair.both(body, {"Prefer": "respond-async"})  # a job: 201
    open_pair.both(body, {"Idempotency-Key": "k"})
    readme_floclab = {"inputs": {**README["inputs"], "law": "floclab"}}
    open_pair.both(json.dumps(readme_floclab).encode(), {})  # a stored law: read in a thread
    open_pair.both(b'{"inputs": {"n_f": 2}}', {})  # a 422
    assert guarded_pair.both(body, {}).status_code == 401
    assert guarded_pair.both(body, {"Authorization": "Bearer wrong"}).status_code == 401
    assert guarded_pair.both(body, {"Authorization": f"Bearer {TOKEN}"}).status_code == 200
    big = json.dumps({"inputs": {**README["inputs"], "t": [1.0] * 200}}).encode()
    assert guarded_pair.both(big, {"Authorization": f"Bearer {TOKEN}"}).status_code == 413
    assert answered == [False] * 6 + [True, False]


def test_a_plain_submission_is_answered_by_the_lean_path(open_pair, guarded_pair, answered):
    scene = json.dumps({"inputs": {"kind": "binary", "t_end": 0.05}}).encode()
    for prefer in ({}, {"Prefer": "respond-async"}):
        r = open_pair.both(scene, prefer, SUBMIT)
        assert r.status_code == 201 and r.headers["location"].startswith("/jobs/")
    assert r.headers["preference-applied"] == "respond-async"
    token = {"Authorization": f"Bearer {TOKEN}"}
    assert guarded_pair.both(scene, token, SUBMIT).status_code == 201
    assert answered == [True, True, True]


def test_what_the_lean_path_hands_on_of_submissions(open_pair, answered):
    scene = {"kind": "binary", "t_end": 0.05}
    body = json.dumps({"inputs": scene}).encode()
    open_pair.both(body, {"Idempotency-Key": "k2"}, SUBMIT)  # replays stay the route's
    assert open_pair.both(body, {"Idempotency-Key": "k2"}, SUBMIT).status_code == 201
    open_pair.both(body, {"Prefer": "respond-sync"}, SUBMIT)  # waited for (here: no worker)
    sweep = {"inputs": {"base": scene, "grid": {"Co": [1e-4, 2e-4]}}}
    open_pair.both(json.dumps(sweep).encode(), {}, "/processes/sweep/execution")
    assert open_pair.both(body, {}, "/processes/nope/execution").status_code == 404
    too_many = json.dumps({"inputs": {"N": 100, "D": 0.05, "t_end": 1}}).encode()
    assert open_pair.both(too_many, {}, SUBMIT).status_code == 413
    assert open_pair.both(b'{"inputs": {"N": "5"}}', {}, SUBMIT).status_code == 422
    assert answered == [False] * 7


@pytest.fixture
def both_ways(answered):
    """Fails the test unless the lean path both answered and handed on some requests."""
    yield
    assert any(answered) and not all(answered), (
        f"lean path answered {sum(answered)}/{len(answered)}"
    )


@HYPOTHESIS
@given(body=bodies(), headers=headers())
def test_generated_requests_are_answered_the_same(open_pair, both_ways, body, headers):
    open_pair.both(body, headers)


@HYPOTHESIS
@given(body=bodies(), headers=headers())
def test_generated_requests_with_a_token_and_a_body_limit(guarded_pair, both_ways, body, headers):
    guarded_pair.both(body, headers)


@HYPOTHESIS
@given(
    body=submissions(),
    headers=headers(),
    process=st.sampled_from(["simulate"] * 6 + ["predict", "sweep", "fit-law", "calibrate", "x"]),
)
def test_generated_submissions_are_answered_the_same(open_pair, both_ways, body, headers, process):
    open_pair.both(body, headers, f"/processes/{process}/execution")


@settings(max_examples=200, deadline=None, suppress_health_check=list(HealthCheck))
@given(
    physical=plausible_physical,
    t=st.one_of(st.none(), st.lists(st.floats(0, 1e6), min_size=1, max_size=20)),
    n_f=st.floats(1, 3),
    prefer=st.sampled_from([None, "respond-sync"]),
    selected=st.one_of(st.none(), selection),
)
def test_valid_predictions_are_answered_by_the_lean_path(
    open_pair, answered, physical, t, n_f, prefer, selected
):
    request: dict[str, Any] = {"inputs": {"physical": physical, "n_f": n_f}}
    if t:
        request["inputs"]["t"] = t
    if selected is not None:
        request["outputs"] = selected
    r = open_pair.both(json.dumps(request).encode(), {"Prefer": prefer} if prefer else {})
    assert answered[-1] == (r.status_code == 200)


# -------------------------------------------------- bodies in several parts
def _asgi(
    app, messages: list[dict], headers: list[tuple[bytes, bytes]], path: str = PATH
) -> list[dict]:
    """The messages ``app`` sends for a POST of ``messages`` to ``path`` (its lifespan
    around it)."""

    async def run() -> list[dict]:
        sent: list[dict] = []
        pending = list(messages)

        async def receive():
            if pending:
                return pending.pop(0)
            await asyncio.sleep(3600)

        async def send(message):
            sent.append(message)

        scope = {
            "type": "http",
            "asgi": {"version": "3.0", "spec_version": "2.4"},
            "http_version": "1.1",
            "method": "POST",
            "scheme": "http",
            "path": path,
            "raw_path": path.encode(),
            "root_path": "",
            "query_string": b"",
            "headers": [(b"host", b"testserver"), *headers],
            "client": ("127.0.0.1", 1),
            "server": ("testserver", 80),
            "state": {},
        }
        async with app.router.lifespan_context(app):
            try:
                await app(scope, receive, send)
            except Exception as exc:  # the route's ClientDisconnect, as uvicorn would see it
                sent.append({"raised": type(exc).__name__})
        return sent

    return asyncio.run(run())


#: the id of a 500 (the route answers a client that left with one, and logs it)
ERROR_ID = re.compile(rb"[0-9a-f]{16}")


def _masked(messages: list[dict]) -> list[dict]:
    return [
        {**m, "body": ERROR_ID.sub(b"<error>", m["body"])} if "body" in m else m for m in messages
    ]


def test_a_body_in_parts_and_a_client_that_leaves(tmp_path, answered):
    body = json.dumps(README).encode()
    length = [(b"content-length", str(len(body)).encode())]
    parts = [
        {"type": "http.request", "body": body[:10], "more_body": True},
        {"type": "http.request", "body": body[10:], "more_body": False},
    ]
    gone = [parts[0], {"type": "http.disconnect"}]
    for messages in (parts, gone):
        lean = _asgi(create_app(_settings(tmp_path / "a")), messages, length)
        full = _asgi(create_app(_settings(tmp_path / "b"), lean_path=False), messages, length)
        assert _masked(lean) == _masked(full)
        if messages is parts:
            assert lean[0]["status"] == 200
    assert lean[0]["status"] == 500 and lean[-1] == {"raised": "ClientDisconnect"}  # the route's
    assert answered == [True]  # the whole body answered; the one cut short handed on


def test_an_error_after_the_job_is_queued_is_the_apps_500(tmp_path, monkeypatch):
    """The lean path stands in front of the app's error middleware: an exception once
    the job is queued is answered as the app answers it (a problem document with an
    error id, the route's bytes) and raised on to the server, and the job is kept
    (never handed on, so never queued twice)."""
    from floclab.service.web.api import processes

    def broken(*args, **kwargs):
        raise RuntimeError("the answer could not be built")

    monkeypatch.setattr(processes, "queued_answer", broken)
    answered_errors: list[str] = []
    server_error = LeanExecution._server_error

    async def spy(self, exc, *args):
        answered_errors.append(type(exc).__name__)
        await server_error(self, exc, *args)

    monkeypatch.setattr(LeanExecution, "_server_error", spy)
    body = json.dumps({"inputs": {"kind": "binary", "t_end": 0.05}}).encode()
    headers = [(b"content-length", str(len(body)).encode()), (b"content-type", b"application/json")]
    message = [{"type": "http.request", "body": body, "more_body": False}]
    apps = {
        "lean": create_app(_settings(tmp_path / "a")),
        "full": create_app(_settings(tmp_path / "b"), lean_path=False),
    }
    sent = {name: _asgi(app, message, headers, SUBMIT) for name, app in apps.items()}
    assert _masked(sent["lean"]) == _masked(sent["full"])
    assert sent["lean"][0]["status"] == 500
    assert b"internal-error" in sent["lean"][1]["body"]
    assert sent["lean"][-1] == {"raised": "RuntimeError"}
    assert answered_errors == ["RuntimeError"]  # the lean path answered it (once: "lean")
    for app in apps.values():  # each queued its one job
        with TestClient(app) as client:
            assert _jobs(client) == 1


def test_an_app_with_a_root_path_hands_every_execution_on(tmp_path, answered):
    """Behind a proxy prefix (FastAPI's root_path) the route resolves the paths: the
    lean path takes nothing."""
    app = create_app(_settings(tmp_path))
    app.root_path = "/floclab"
    with TestClient(app) as client:
        r = client.post(PATH, content=json.dumps(README).encode())
    assert r.status_code == 200 and len(r.json()["D_f_um"]) == 3
    assert answered == [False]


def test_middleware_added_after_create_app_sees_every_answer(tmp_path, answered):
    """A deployer's middleware (CORS, compression, a header) wraps the app's stack;
    the lean path answers in front of it, so adding one turns the path off."""

    class Stamp:
        def __init__(self, app):
            self.app = app

        async def __call__(self, scope, receive, send):
            async def stamped(message):
                if message["type"] == "http.response.start":
                    message = {**message, "headers": [*message["headers"], (b"x-stamp", b"1")]}
                await send(message)

            await self.app(scope, receive, stamped)

    app = create_app(_settings(tmp_path))
    assert app.lean is not None
    app.add_middleware(Stamp)
    assert app.lean is None
    scene = json.dumps({"inputs": {"kind": "binary", "t_end": 0.05}}).encode()
    with TestClient(app) as client:
        predicted = client.post(PATH, content=json.dumps(README).encode())
        queued = client.post(SUBMIT, content=scene, headers={"Prefer": "respond-async"})
    assert predicted.status_code == 200 and predicted.headers["x-stamp"] == "1"
    assert queued.status_code == 201 and queued.headers["x-stamp"] == "1"
    assert answered == []  # the lean path was never entered


def test_a_content_length_of_non_ascii_digits_is_the_apps(tmp_path, answered):
    """'²' is a digit to str.isdigit but not to int(): the lean path hands the request
    on (it used to raise in front of the app's error handling), and the app answers."""
    body = json.dumps(README).encode()
    headers = [(b"content-length", "²".encode("latin-1"))]
    message = [{"type": "http.request", "body": body, "more_body": False}]
    lean = _asgi(create_app(_settings(tmp_path / "a")), message, headers)
    full = _asgi(create_app(_settings(tmp_path / "b"), lean_path=False), message, headers)
    assert _masked(lean) == _masked(full)
    assert lean[0]["status"] == 200
    assert answered == [False]
