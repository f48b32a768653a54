"""Uploaded images: body size limit while streaming, content types, bounded decoding.

Order of checks for an image, cheapest first: empty body; the header (PIL opens lazily and
reads only the header) gives format and declared size, refused above VPR_MAX_PIXELS before
any pixel is decoded; then a decode that fails on truncated JPEG/PNG data instead of
returning a half-grey picture.

Working size: a photo whose longer side is above VPR_MAX_SIDE is reduced to that side before
feature extraction, and decoding materialises no more than it needs. JPEG (and MPO, the
multi-picture JPEG phone cameras write) is decoded in the DCT domain at 1/2, 1/4 or 1/8 scale
(libjpeg's scaled decoding, PIL's draft mode), greyscale only, at the smallest scale that is
still at least the working size, then reduced by pixel area. No other format's codec decodes
reduced: PNG, WebP, TIFF, BMP, GIF and PPM are decoded whole at 8 bits per pixel in their own
mode (VPR_MAX_PIXELS bounds that: 25 MP is at most ~100 MB for RGBA, 25 MB for grey or 1-bit),
converted to grey and reduced at once, inside the request's turn (VPR_MAX_INFLIGHT), so at most
that many such decodes run at any time. Multi-frame files (MPO, animated GIF/WebP,
multi-page TIFF) are localized on their first frame.
"""

from __future__ import annotations

import io
import json
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
from PIL import Image
from starlette.datastructures import FormData, UploadFile
from starlette.requests import Request
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.api.errors import PayloadTooLarge, UnsupportedMediaType
from app.errors import ImageTooLarge, InvalidImage
from app.features import to_gray

# PIL's default ImageFile.LOAD_TRUNCATED_IMAGES = False makes a truncated file an error on
# load(), never a partially grey picture; the tests check that it stays so.

FORMATS = {"JPEG", "MPO", "PNG", "BMP", "TIFF", "WEBP", "PPM", "GIF"}
DCT_FORMATS = {"JPEG", "MPO"}  # decoded reduced (1/2, 1/4, 1/8) by libjpeg
# A progressive JPEG is decoded once per scan: camera files have 1 (baseline) to ~10 per
# picture, and a crafted one thousands, each a pass over the whole coefficient buffer.
MAX_JPEG_SCANS = 64
IMAGE_TYPES = ("image/jpeg", "image/png", "image/bmp", "image/tiff", "image/webp")
_PIL_GREY_MODES = ("L", "RGB", "RGBA", "P", "PA", "LA", "CMYK", "YCbCr", "1", "RGBX")


@dataclass(frozen=True)
class ImageHeader:
    """What an image's header declares: format and size in pixels (nothing decoded)."""

    format: str
    width: int
    height: int


@dataclass(frozen=True)
class Photo:
    """A decoded upload at working size.

    gray: (h, w) uint8 greyscale (ITU-R 601 luma); width, height: the size as sent;
    scale: (sx, sy) working pixels per sent pixel along x and y (1.0 when not reduced);
    format: the header's format name (JPEG, MPO, PNG...).
    """

    gray: np.ndarray
    width: int
    height: int
    scale: tuple[float, float]
    format: str

    @property
    def reduced(self) -> bool:
        return self.scale != (1.0, 1.0)


def working_size(width: int, height: int, max_side: int | None) -> tuple[int, int]:
    """(w, h) a width x height photo is reduced to: longer side at most ``max_side``."""
    if max_side is None or max(width, height) <= max_side:
        return width, height
    s = max_side / max(width, height)
    return max(1, round(width * s)), max(1, round(height * s))


def _open(data: bytes, max_pixels: int) -> tuple[Image.Image, ImageHeader]:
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
        raise InvalidImage(
            f"unsupported image format {img.format}; send JPEG, PNG, WebP, TIFF or BMP"
        )
    if width == 0 or height == 0:
        raise InvalidImage(f"image has no pixels ({width}x{height})")
    if img.format in DCT_FORMATS:
        # entropy-coded data stuffs every 0xFF with 0x00, so 0xFFDA is always a start of scan
        scans = data.count(b"\xff\xda")
        if scans > MAX_JPEG_SCANS:
            raise InvalidImage(
                f"JPEG has {scans} scans, more than the {MAX_JPEG_SCANS} accepted; save it "
                "as a baseline or ordinary progressive JPEG"
            )
    return img, ImageHeader(str(img.format), int(width), int(height))


def read_header(data: bytes, max_pixels: int) -> ImageHeader:
    """The format and declared size of an encoded image, checked; nothing is decoded.

    Raises InvalidImage and ImageTooLarge as ``decode_photo`` does before decoding.
    """
    return _open(data, max_pixels)[1]


def decode_cost(header: ImageHeader, max_side: int | None) -> int:
    """Pixels a decode at working size touches: the working size plus, for formats decoded
    whole, the full image (the unit the localize queue orders requests by)."""
    w, h = working_size(header.width, header.height, max_side)
    if header.format in DCT_FORMATS:
        return w * h
    return w * h + header.width * header.height // 4


def decode_photo(data: bytes, max_pixels: int, max_side: int | None = None) -> Photo:
    """The photo at working size (longer side at most ``max_side``; None = as sent).

    Raises InvalidImage (empty, not an image, truncated, unsupported format) and
    ImageTooLarge (declared width x height above ``max_pixels``; nothing decoded).
    """
    img, header = _open(data, max_pixels)
    width, height = header.width, header.height
    tw, th = working_size(width, height, max_side)
    if header.format in DCT_FORMATS and (tw, th) != (width, height):
        # the smallest DCT scale whose output is still >= the working size, grey only
        img.draft("L", (tw, th))
    try:
        img.load()  # the first frame of a multi-frame file
    except Exception as exc:
        raise InvalidImage(f"{header.format} image is truncated or corrupt ({exc})") from exc
    gray: np.ndarray
    if img.mode in _PIL_GREY_MODES:
        gray = np.asarray(img if img.mode == "L" else img.convert("L"), dtype=np.uint8)
    else:
        gray = to_gray(np.asarray(img))  # 16-bit or float images: the features' dtype rule
    img.close()
    if gray.shape != (th, tw):
        gray = cv2.resize(gray, (tw, th), interpolation=cv2.INTER_AREA)
    scale = (tw / width, th / height)
    return Photo(np.ascontiguousarray(gray), width, height, scale, header.format)


def decode_image(data: bytes, max_pixels: int, max_side: int | None = None) -> np.ndarray:
    """(H, W) uint8 greyscale of an encoded image (``decode_photo(...).gray``)."""
    return decode_photo(data, max_pixels, max_side).gray


def check_image_content_type(content_type: str | None) -> None:
    """Raise UnsupportedMediaType (415) unless the type is image/*."""
    main = (content_type or "").split(";")[0].strip().lower()
    if not main.startswith("image/"):
        raise UnsupportedMediaType(
            f"content type {main or '(none)'!r} is not accepted; send the image as a multipart "
            "field 'image' or as a raw body with an image/* content type"
        )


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
        refuse_repeated_fields(form)
        field = form.get("image")
        if field is None:
            raise InvalidImage("missing multipart field 'image' (the photo to localize)")
        if not isinstance(field, UploadFile):
            raise InvalidImage("multipart field 'image' must be a file, not a text value")
        return await field.read()
    if not content_type:
        raise UnsupportedMediaType(
            "no content type; send the image as a multipart field 'image' or as a raw body "
            "with an image/* content type"
        )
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
