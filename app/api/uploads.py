"""Uploaded images in a request: body size limit while streaming, content types, the image
bytes of a multipart field or a raw body. Decoding them is ``app.api.photos`` (its names are
re-exported here).
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Callable

from starlette.datastructures import FormData, UploadFile
from starlette.requests import Request
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.api.errors import PayloadTooLarge, UnsupportedMediaType
from app.api.photos import (  # noqa: F401 - re-exported: the routes import them from here
    DCT_FORMATS,
    FORMATS,
    MAX_JPEG_SCANS,
    READABLE,
    ImageHeader,
    Photo,
    decode_cost,
    decode_image,
    decode_photo,
    read_header,
    work_cost,
    working_size,
)
from app.errors import InvalidImage

IMAGE_TYPES = ("image/jpeg", "image/png", "image/bmp", "image/tiff", "image/webp")
ACCEPTED = (
    f"send the photo ({READABLE}) as a multipart/form-data field 'image', or as a raw body "
    "with an image/* content type such as image/jpeg or image/webp (any image/* will do: the "
    "format is read from the bytes)"
)


def check_image_content_type(content_type: str | None) -> None:
    """Raise UnsupportedMediaType (415) unless the type is image/*."""
    main = (content_type or "").split(";")[0].strip().lower()
    if not main.startswith("image/"):
        raise UnsupportedMediaType(f"content type {main or '(none)'!r} is not accepted; {ACCEPTED}")


EARLY_BYTES = 64 * 1024  # enough of a raw body for the image header (JPEG: after its EXIF)


async def read_image_bytes(
    request: Request, check_header: Callable[[bytes], None] | None = None
) -> bytes:
    """The image bytes of a multipart field ``image`` or of a raw image/* body.

    ``check_header(first_bytes)`` runs once the first EARLY_BYTES of a raw body are in, so
    that a request can be refused (too many pixels, no turn for it) before the rest of its
    body is read; the server then discards the rest without keeping it.
    """
    content_type = request.headers.get("content-type", "")
    if content_type.lower().startswith("multipart/form-data"):
        form = await request.form(max_files=2, max_fields=10)
        try:
            refuse_repeated_fields(form)
            field = form.get("image")
            if field is None:
                raise InvalidImage("missing multipart field 'image' (the photo to localize)")
            if not isinstance(field, UploadFile):
                raise InvalidImage("multipart field 'image' must be a file, not a text value")
            return await field.read()
        finally:  # its spooled files (on disk past 1 MB) go now, not when collected
            await form.close()
    if not content_type:
        raise UnsupportedMediaType(f"no content type; {ACCEPTED}")
    check_image_content_type(content_type)
    chunks: list[bytes] = []
    size = 0
    async for chunk in request.stream():
        chunks.append(chunk)
        size += len(chunk)
        if check_header is not None and size >= EARLY_BYTES:
            check_header(b"".join(chunks))
            check_header = None
    return b"".join(chunks)


def refuse_repeated_fields(form: FormData) -> None:
    """InvalidImage (400) naming a field sent more than once: which one was meant is not
    ours to guess (a parser keeps the last and drops the others without a word)."""
    counts = Counter(key for key, _ in form.multi_items())
    repeated = sorted(key for key, n in counts.items() if n > 1)
    if repeated:
        names = ", ".join(f"{key!r} ({counts[key]} times)" for key in repeated)
        raise InvalidImage(f"multipart field sent more than once: {names}; send each once")


async def refuse_repeated_form_fields(request: Request) -> None:
    """``refuse_repeated_fields`` of a request's form (parsed once, then cached)."""
    refuse_repeated_fields(await request.form())


MAX_HEADER_BYTES = 16 * 1024  # all request headers together, as nginx's default buffers


class BodyLimitMiddleware:
    """Refuses request bodies over ``limit`` bytes with 413, without reading them whole, and
    headers over MAX_HEADER_BYTES in all with 431.

    A declared Content-Length over the limit is refused before any body byte is read; a
    streamed (chunked) body is counted as it arrives and refused as soon as it passes.
    """

    def __init__(self, app: ASGIApp, limit: int) -> None:
        self.app = app
        self.limit = limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = None
        headers = scope.get("headers", ())
        if sum(len(name) + len(value) + 4 for name, value in headers) > MAX_HEADER_BYTES:
            detail = (
                f"request headers are larger than {MAX_HEADER_BYTES} bytes in all; send "
                "fewer or shorter headers"
            )
            await _send_json(send, 431, detail)
            return
        for name, value in headers:
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = None
        if declared is not None and declared > self.limit:
            await _send_json(send, 413, PayloadTooLarge(self.limit).detail)
            return
        seen = 0

        async def limited() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.limit:
                    raise PayloadTooLarge(self.limit)
            return message

        await self.app(scope, limited, send)


async def _send_json(send: Send, status: int, detail: str) -> None:
    body = json.dumps({"detail": detail}).encode()
    headers = [
        (b"content-type", b"application/json"),
        (b"content-length", str(len(body)).encode()),
        (b"connection", b"close"),  # the unread body stays on the socket
    ]
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": body})
