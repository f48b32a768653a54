"""The admin token, checked before a byte of an admin request's body is read.

``check_admin`` is the one rule (403 when the admin API is disabled, 401 for a missing or
wrong token); the routes' ``AdminDep`` applies it, and ``AdminGateMiddleware`` applies it to
every request under ``/admin`` before the app sees it: an unauthenticated request is answered
without its body being read or parsed (no form parsing, so a flood of fields cannot be what
it hears about; no ``100 Continue`` to an ``Expect: 100-continue``). The connection stays
open: what the client still sends of the body is discarded by the server as it arrives
(within VPR_READ_TIMEOUT_S), where closing at once would reset the connection under a client
still sending, and lose it the answer.
"""

from __future__ import annotations

import hmac
import json

from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Receive, Scope, Send

from app.settings import Settings

ADMIN_PREFIX = "/admin"
CHALLENGE = {"WWW-Authenticate": "Bearer"}


def check_admin(settings: Settings, authorization: str | None) -> None:
    """Raise HTTPException 403 when admin is disabled (no VPR_ADMIN_TOKEN), 401 when the
    ``Authorization`` header's value is not ``Bearer <the token>``."""
    if not settings.admin_enabled:
        raise HTTPException(
            403, "the admin API is disabled; set VPR_ADMIN_TOKEN on the server to enable it"
        )
    scheme, _, token = (authorization or "").strip().partition(" ")
    if scheme.lower() != "bearer" or not token.strip():
        raise HTTPException(
            401, "missing admin token; send 'Authorization: Bearer <token>'", CHALLENGE
        )
    assert settings.admin_token is not None
    expected = settings.admin_token.get_secret_value().encode()
    if not hmac.compare_digest(token.strip().encode(), expected):
        raise HTTPException(401, "wrong admin token", CHALLENGE)


def is_admin_path(path: str) -> bool:
    return path == ADMIN_PREFIX or path.startswith(ADMIN_PREFIX + "/")


class AdminGateMiddleware:
    """Answers an admin request that ``check_admin`` refuses before the app reads it."""

    def __init__(self, app: ASGIApp, settings: Settings) -> None:
        self.app = app
        self.settings = settings

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or not is_admin_path(scope.get("path", "")):
            await self.app(scope, receive, send)
            return
        authorization = None
        for name, value in scope.get("headers", ()):
            if name == b"authorization":
                authorization = value.decode("latin-1")
        try:
            check_admin(self.settings, authorization)
        except HTTPException as refused:
            body = json.dumps({"detail": refused.detail}).encode()
            headers = [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
            ]
            extra = refused.headers or {}
            headers += [(k.lower().encode(), v.encode()) for k, v in extra.items()]
            start = {"type": "http.response.start", "status": refused.status_code}
            await send({**start, "headers": headers})
            await send({"type": "http.response.body", "body": body})
            return
        await self.app(scope, receive, send)
