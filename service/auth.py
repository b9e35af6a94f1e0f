"""Optional bearer token guarding every write.

When ``FLOCLAB_API_TOKEN`` is set, every request with a method that changes
state (POST, PUT, PATCH, DELETE) must carry ``Authorization: Bearer
<token>``; reads stay open. The check is one app-wide dependency
(:func:`guard_writes`, installed by the app factory), so no route repeats
it and a new write route is guarded without anyone remembering to.

The header is read here rather than through FastAPI's ``HTTPBearer``
dependency: a sub-dependency is solved on every request, reads included,
and costs more than the check. The OpenAPI document declares the scheme
(:data:`SECURITY_SCHEMES`) where the token is enforced (``api/openapi.py``).
"""

from __future__ import annotations

import hmac

from fastapi import Request
from fastapi.security.utils import get_authorization_scheme_param

from .problems import UNAUTHORIZED, Problem

WRITE_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})

#: the OpenAPI security scheme of the token (FastAPI's HTTPBearer would declare the same)
SECURITY_SCHEMES = {
    "HTTPBearer": {
        "type": "http",
        "scheme": "bearer",
        "description": "FLOCLAB_API_TOKEN, required for writes when set",
    }
}


def bearer_token(authorization: str | None) -> str:
    """The credentials of an ``Authorization: Bearer <token>`` header, else ''
    (as FastAPI's HTTPBearer reads it: scheme case-insensitive, token stripped)."""
    scheme, credentials = get_authorization_scheme_param(authorization)
    if not (authorization and scheme and credentials) or scheme.lower() != "bearer":
        return ""
    return credentials


async def guard_writes(request: Request) -> None:
    """Refuse a write without the configured token (401 problem)."""
    token = request.app.state.settings.api_token
    if not token or request.method not in WRITE_METHODS:
        return
    given = bearer_token(request.headers.get("authorization"))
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
