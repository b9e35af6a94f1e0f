"""Optional bearer token guarding every write.

When ``FLOCLAB_API_TOKEN`` is set, every request with a method that changes
state (POST, PUT, PATCH, DELETE) must carry ``Authorization: Bearer
<token>``; reads stay open. The check is one app-wide dependency
(:func:`guard_writes`, installed by the app factory), so no route repeats
it and a new write route is guarded without anyone remembering to.
"""

from __future__ import annotations

import hmac

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from .problems import UNAUTHORIZED, Problem

WRITE_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})

_bearer = HTTPBearer(
    auto_error=False, description="FLOCLAB_API_TOKEN, required for writes when set"
)


async def guard_writes(
    request: Request, credentials: HTTPAuthorizationCredentials | None = Depends(_bearer)
) -> None:
    """Refuse a write without the configured token (401 problem)."""
    token = request.app.state.settings.api_token
    if not token or request.method not in WRITE_METHODS:
        return
    given = credentials.credentials if credentials else ""
    if not hmac.compare_digest(given.encode(), token.encode()):
        raise Problem(
            401,
            "Unauthorized",
            "this service requires 'Authorization: Bearer <token>' for writes"
            if not given
            else "the bearer token is not the one this service was started with",
            type=UNAUTHORIZED,
            headers={"WWW-Authenticate": 'Bearer realm="floclab"'},
        )
