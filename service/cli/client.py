"""A small httpx client of the floclab service (used by the CLI, the benchmark and tests).

    client = Client("http://127.0.0.1:8000", token=None)
    job = client.submit("simulate", {"scene": {...}})
    job = client.wait(job["jobID"], timeout=120)
    client.download_trajectory(job["jobID"], "run.h5md")

Every error answer of the service is a problem document; it is raised as
:class:`ApiError` with the status, the title and the detail (and the bad
fields of a 422) in its message.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx

DEFAULT_URL = "http://127.0.0.1:8000"
TERMINAL = ("successful", "failed", "dismissed")


class ApiError(RuntimeError):
    """A problem+json answer (or any non-2xx answer) of the service."""

    def __init__(self, status: int, problem: dict[str, Any]):
        self.status = status
        self.problem = problem
        text = f"{status} {problem.get('title', 'error')}"
        if problem.get("detail"):
            text += f": {problem['detail']}"
        super().__init__(text)


def default_url() -> str:
    return os.environ.get("FLOCLAB_URL", DEFAULT_URL)


def default_token() -> str | None:
    return os.environ.get("FLOCLAB_API_TOKEN") or None


class Client:
    """Talks to one service. ``token``: the bearer token for writes (FLOCLAB_API_TOKEN)."""

    def __init__(
        self,
        url: str | None = None,
        *,
        token: str | None = None,
        timeout: float = 30.0,
        transport: httpx.BaseTransport | None = None,
    ):
        headers = {"Accept": "application/json"}
        token = token if token is not None else default_token()
        if token:
            headers["Authorization"] = f"Bearer {token}"
        self.http = httpx.Client(
            base_url=url or default_url(), headers=headers, timeout=timeout, transport=transport
        )

    def close(self) -> None:
        self.http.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------ plumbing
    def _check(self, response: httpx.Response) -> httpx.Response:
        if response.is_success:
            return response
        try:
            problem = response.json()
        except ValueError:
            problem = {"title": response.reason_phrase, "detail": response.text[:500]}
        raise ApiError(response.status_code, problem)

    def get(self, path: str, **params) -> Any:
        return self._check(
            self.http.get(path, params={k: v for k, v in params.items() if v is not None})
        ).json()

    # --------------------------------------------------------------- reads
    def health(self) -> dict:
        return self.get("/health")

    def processes(self) -> dict:
        return self.get("/processes")

    def process(self, process_id: str) -> dict:
        return self.get(f"/processes/{process_id}")

    def job(self, job_id: str) -> dict:
        return self.get(f"/jobs/{job_id}")

    def jobs(
        self,
        *,
        status: str | None = None,
        process: str | None = None,
        parent: str | None = None,
        limit: int = 50,
        offset: int = 0,
    ) -> dict:
        return self.get(
            "/jobs", status=status, processID=process, parent=parent, limit=limit, offset=offset
        )

    def results(self, job_id: str) -> dict:
        return self.get(f"/jobs/{job_id}/results")

    def laws(self) -> dict:
        return self.get("/laws")

    def law(self, law_id: str) -> dict:
        return self.get(f"/laws/{law_id}")

    def download_trajectory(self, job_id: str, path: str | Path) -> Path:
        path = Path(path)
        with self.http.stream("GET", f"/jobs/{job_id}/trajectory") as response:
            if not response.is_success:
                response.read()
                self._check(response)
            with path.open("wb") as out:
                for chunk in response.iter_bytes():
                    out.write(chunk)
        return path

    def events(self, job_id: str, *, timeout: float = 600) -> Iterator[tuple[str, dict]]:
        """The job's Server-Sent Events as (event, data) pairs, until the stream ends."""
        with self.http.stream(
            "GET",
            f"/jobs/{job_id}/events",
            params={"timeout": timeout},
            timeout=httpx.Timeout(self.http.timeout.connect, read=timeout + 30),
        ) as response:
            if not response.is_success:
                response.read()
                self._check(response)
            event = "message"
            data: list[str] = []
            for line in response.iter_lines():
                if not line:
                    if data:
                        yield event, json.loads("\n".join(data))
                    event, data = "message", []
                elif line.startswith("event:"):
                    event = line[6:].strip()
                elif line.startswith("data:"):
                    data.append(line[5:].strip())

    # -------------------------------------------------------------- writes
    def execute(
        self,
        process_id: str,
        inputs: dict,
        *,
        respond_async: bool = True,
        idempotency_key: str | None = None,
    ) -> httpx.Response:
        """POST an execute request; the raw response (201 statusInfo or 200 results)."""
        headers = {}
        if respond_async:
            headers["Prefer"] = "respond-async"
        if idempotency_key:
            headers["Idempotency-Key"] = idempotency_key
        return self._check(
            self.http.post(
                f"/processes/{process_id}/execution", json={"inputs": inputs}, headers=headers
            )
        )

    def submit(self, process_id: str, inputs: dict, *, idempotency_key: str | None = None) -> dict:
        """Queue a job; its statusInfo."""
        return self.execute(process_id, inputs, idempotency_key=idempotency_key).json()

    def run_sync(self, process_id: str, inputs: dict) -> dict:
        """Run a synchronous process (predict) and return its results."""
        return self.execute(process_id, inputs, respond_async=False).json()

    def dismiss(self, job_id: str) -> dict:
        return self._check(self.http.delete(f"/jobs/{job_id}")).json()

    # ------------------------------------------------------------- polling
    def wait(
        self,
        job_id: str,
        *,
        timeout: float = 600,
        poll: float = 0.5,
        until: tuple[str, ...] = TERMINAL,
        on_update=None,
    ) -> dict:
        """Poll until the job is in one of ``until`` (default: a final state).

        Raises TimeoutError (with the last status) after ``timeout`` seconds.
        """
        deadline = time.monotonic() + timeout
        while True:
            info = self.job(job_id)
            if on_update is not None:
                on_update(info)
            if info["status"] in until:
                return info
            if time.monotonic() > deadline:
                raise TimeoutError(
                    f"job {job_id} still {info['status']} after {timeout:.0f} s: {info.get('message')}"
                )
            time.sleep(poll)


def remote_predict(url: str, request: dict) -> dict:
    """``floclab predict --server URL``: the request run by the service's predict; its outputs.

    A problem answer raises ValueError naming the status and the bad fields (or
    the detail), which the command prints as its error.
    """
    with Client(url, timeout=60.0) as client:
        try:
            data = client.run_sync("predict", request)
        except ApiError as err:
            problem = err.problem
            errors = problem.get("errors") if isinstance(problem, dict) else None
            detail: object
            if errors:
                detail = "; ".join(f"{e.get('field')}: {e.get('message')}" for e in errors)
            elif isinstance(problem, dict):
                detail = problem.get("detail") or problem.get("title") or problem
            else:
                detail = problem
            raise ValueError(f"server answered {err.status}: {detail}") from None
    return data.get("outputs", data) if isinstance(data, dict) else data
