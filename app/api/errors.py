"""Maps domain errors (app.errors) to HTTP status codes; every error answer is JSON.

The body is always ``{"detail": "<what is wrong>", ...}`` (a string, so clients can show it);
validation errors add ``errors`` with FastAPI's per-field list.

| error                                   | status |
|-----------------------------------------|--------|
| InvalidImage (empty, not an image, ...) | 400    |
| ImageTooLarge, body over the limit      | 413    |
| wrong content type                      | 415    |
| MapNotChosen (several maps, no ?map=)   | 400    |
| NotFound (a map, image, job, session)   | 404    |
| BackendUnavailable (map lacks data)     | 422    |
| request validation (k, pose fields...)  | 422    |
| BackendNotImplemented                   | 501    |
| MapNotReady                             | 503    |
| Overloaded (VPR_MAX_INFLIGHT + QUEUE)   | 503    |
| Conflict (a rebuild is running)         | 409    |
| MapReadOnly (admin write, read-only map) | 409   |
| MapError (map on disk damaged)          | 503    |
| StorageUnavailable (store locked, gone) | 503    |
| StorageFull (no space left on the disk) | 507    |
| NoFeaturesError                         | 422    |
| ValueError from the core (bad argument) | 422    |
| client went away before its request was in | 499 (logged, never sent) |

Every 503 carries Retry-After; a 409 about a running job carries its ``job_id``.
"""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.exceptions import HTTPException
from starlette.requests import ClientDisconnect
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.errors import (
    BackendNotImplemented,
    BackendUnavailable,
    Conflict,
    ImageTooLarge,
    InvalidImage,
    MapError,
    MapNotChosen,
    MapNotReady,
    NoFeaturesError,
    NotFound,
    Overloaded,
    StorageFull,
    StorageUnavailable,
    VprError,
)

log = logging.getLogger("app.api")

CLIENT_GONE = 499  # nginx's "client closed request": recorded, never sent


class UnsupportedMediaType(InvalidImage):
    """The request's content type is neither multipart/form-data nor image/*."""


class PayloadTooLarge(HTTPException):
    """The request body is over VPR_MAX_UPLOAD_MB (raised while it streams in)."""

    def __init__(self, limit: int) -> None:
        super().__init__(
            413,
            f"request body is larger than {limit} bytes; send a smaller image or raise "
            "VPR_MAX_UPLOAD_MB",
        )


# Checked in order: the first matching class wins (subclasses before their bases).
STATUS: tuple[tuple[type[Exception], int], ...] = (
    (ImageTooLarge, 413),
    (UnsupportedMediaType, 415),
    (InvalidImage, 400),
    (MapNotChosen, 400),
    (NotFound, 404),
    (BackendNotImplemented, 501),
    (BackendUnavailable, 422),
    (NoFeaturesError, 422),
    (Conflict, 409),
    (MapNotReady, 503),
    (Overloaded, 503),
    (MapError, 503),
    (StorageUnavailable, 503),
    (StorageFull, 507),
    (ValueError, 422),
)

JSON_TYPE = "application/json"


def status_of(exc: Exception) -> int | None:
    for cls, status in STATUS:
        if isinstance(exc, cls):
            return status
    return None


def _json(
    status: int, detail: str, headers: dict[str, str] | None = None, **extra: Any
) -> JSONResponse:
    return JSONResponse({"detail": detail, **extra}, status_code=status, headers=headers)


def install_error_handlers(app: FastAPI) -> None:
    """Register the handlers that turn every error into a JSON answer with a 4xx/5xx code."""

    async def on_domain_error(request: Request, exc: Exception) -> JSONResponse:
        status = status_of(exc)
        if status is None:  # not ours: a bug, logged, answered without internals
            log.exception("unhandled error on %s %s", request.method, request.url.path)
            return _json(500, "internal error; see the server log")
        headers = None
        if status == 503:
            headers = {"Retry-After": str(getattr(exc, "retry_after", 5))}
        extra = {}
        if isinstance(exc, Conflict) and exc.job_id is not None:
            extra["job_id"] = exc.job_id
        return _json(status, str(exc) or type(exc).__name__, headers, **extra)

    async def on_client_gone(request: Request, exc: Exception) -> Response:
        # Nobody is left to read an answer; the request log records it (499, or 408 when the
        # body missed its read deadline). No traceback: this is the client's doing.
        return Response(status_code=CLIENT_GONE)

    async def on_http_error(request: Request, exc: HTTPException) -> JSONResponse:
        detail = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
        return _json(exc.status_code, detail, dict(exc.headers or {}) or None)

    async def on_validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = exc.errors()
        parts = []
        for err in errors:
            where = ".".join(str(p) for p in err.get("loc", ()) if p != "body")
            parts.append(f"{where}: {err.get('msg', 'invalid')}")
        sent = request.headers.get("content-type", "").split(";")[0].strip().lower()
        if any(tuple(e.get("loc", ())) == ("body",) for e in errors) and sent != JSON_TYPE:
            # a JSON body sent without its header is read as bytes, not as the object
            said = f"Content-Type: {sent}" if sent else "no Content-Type"
            return _json(
                422,
                f"the body must be a JSON object sent with the header Content-Type: {JSON_TYPE} "
                f"(this request has {said})",
                errors=[{"loc": ["header", "content-type"], "msg": "not JSON", "type": "json"}],
            )
        clean = [
            {"loc": list(e.get("loc", ())), "msg": e.get("msg"), "type": e.get("type")}
            for e in errors
        ]
        return _json(422, "invalid request: " + "; ".join(parts), errors=clean)

    app.add_exception_handler(ClientDisconnect, on_client_gone)
    app.add_exception_handler(HTTPException, on_http_error)  # type: ignore[arg-type]
    app.add_exception_handler(RequestValidationError, on_validation_error)  # type: ignore[arg-type]
    app.add_exception_handler(VprError, on_domain_error)
    app.add_exception_handler(ValueError, on_domain_error)
    # Anything else is a bug: UnhandledErrorMiddleware answers it (Starlette's own last
    # resort would re-raise it to the server, which then drops the keep-alive connection
    # without saying so, and the client's next request on it fails).


class UnhandledErrorMiddleware:
    """A JSON 500 for an exception no handler took, logged with its traceback; the
    connection stays usable (the server discards what is left of the request's body)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = False

        async def tracking_send(message: Message) -> None:
            nonlocal started
            started = started or message["type"] == "http.response.start"
            await send(message)

        try:
            await self.app(scope, receive, tracking_send)
        except Exception:
            log.exception("unhandled error on %s %s", scope.get("method"), scope.get("path"))
            if started:  # half an answer is out: only closing the connection can tell
                raise
            await _json(500, "internal error; see the server log")(scope, receive, send)
