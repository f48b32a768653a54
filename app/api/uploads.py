"""Uploaded images: body size limit while streaming, content types, safe decoding.

Order of checks for an image, cheapest first: empty body; the header (PIL opens lazily and
reads only the header) gives format and declared size, refused above VPR_MAX_PIXELS before
any pixel is decoded; then a full decode that fails on truncated JPEG/PNG data instead of
returning a half-grey picture.
"""

from __future__ import annotations

import io
import json

import numpy as np
from PIL import Image
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.api.errors import PayloadTooLarge, UnsupportedMediaType
from app.errors import ImageTooLarge, InvalidImage
from app.features import to_gray

# PIL's default ImageFile.LOAD_TRUNCATED_IMAGES = False makes a truncated file an error on
# load(), never a partially grey picture; the tests check that it stays so.

FORMATS = {"JPEG", "PNG", "BMP", "TIFF", "WEBP", "PPM", "GIF"}
IMAGE_TYPES = ("image/jpeg", "image/png", "image/bmp", "image/tiff", "image/webp")


def decode_image(data: bytes, max_pixels: int) -> np.ndarray:
    """(H, W) uint8 greyscale of an encoded image (ITU-R 601 luma, as cv2's BGR2GRAY).

    Raises InvalidImage (empty, not an image, truncated, unsupported format) and
    ImageTooLarge (declared width x height above ``max_pixels``; nothing decoded).
    """
    if not data:
        raise InvalidImage("empty image: the request carried no image bytes")
    try:
        img = Image.open(io.BytesIO(data))  # lazy: reads the header only
    except Image.DecompressionBombError as exc:
        # The header already declares more than the decoder's own safety limit, which is far
        # above any sensible VPR_MAX_PIXELS: answer with our limit, not the decoder's.
        raise ImageTooLarge(
            f"image declares more pixels than the limit of {max_pixels} (VPR_MAX_PIXELS); "
            f"send a smaller image ({exc})"
        ) from exc
    except Exception as exc:
        raise InvalidImage(
            f"not a readable image ({len(data)} bytes); send a JPEG or PNG file"
        ) from exc
    width, height = img.size
    if width * height > max_pixels:
        raise ImageTooLarge(
            f"image is {width}x{height} = {width * height} pixels, above the limit of "
            f"{max_pixels} (VPR_MAX_PIXELS); send a smaller image"
        )
    if img.format not in FORMATS:
        raise InvalidImage(f"unsupported image format {img.format}; send JPEG or PNG")
    if width == 0 or height == 0:
        raise InvalidImage(f"image has no pixels ({width}x{height})")
    try:
        img.load()
    except Exception as exc:
        raise InvalidImage(f"{img.format} image is truncated or corrupt ({exc})") from exc
    if img.mode in ("L", "RGB", "RGBA", "P", "LA", "CMYK", "YCbCr", "1"):
        return np.asarray(img.convert("L"), dtype=np.uint8)
    return to_gray(np.asarray(img))  # 16-bit or float images: the features' dtype rule


def check_image_content_type(content_type: str | None) -> None:
    """Raise UnsupportedMediaType (415) unless the type is image/*."""
    main = (content_type or "").split(";")[0].strip().lower()
    if not main.startswith("image/"):
        raise UnsupportedMediaType(
            f"content type {main or '(none)'!r} is not accepted; send the image as a multipart "
            "field 'image' or as a raw body with an image/* content type"
        )


class BodyLimitMiddleware:
    """Refuses request bodies over ``limit`` bytes with 413, without reading them whole.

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
        for name, value in scope.get("headers", ()):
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
