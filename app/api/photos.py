"""Uploaded photos: the header checked, the work priced, the pixels decoded at working size.

Order of checks for an image, cheapest first: empty body; the header (PIL opens lazily and
reads only the header) gives format, declared size and EXIF orientation, refused above
VPR_MAX_PIXELS before any pixel is decoded; then a decode that fails on damaged data
instead of returning a half-grey picture: a truncated file, and a JPEG whose header declares
more rows than its data holds (libjpeg-turbo's warnings are errors here, ``strict``).

Working size: a photo whose longer side is above VPR_MAX_SIDE is reduced to that side before
feature extraction, and decoding materialises no more than it needs. JPEG (and MPO, the
multi-picture JPEG phone cameras write) is decoded in the DCT domain at the smallest of
libjpeg-turbo's scales (1/8 to 1) whose output is still at least the working size, greyscale
only, then reduced by pixel area. No other format's codec decodes reduced: PNG, WebP, TIFF,
BMP, GIF and PPM are decoded whole at 8 bits per pixel in their own mode (VPR_MAX_PIXELS
bounds that: 25 MP is at most ~100 MB for RGBA, 25 MB for grey or 1-bit), converted to grey
and reduced at once, inside the request's turn (VPR_MAX_INFLIGHT), so at most that many such
decodes run at any time. Multi-frame files (MPO, animated GIF/WebP, multi-page TIFF) are
localized on their first frame. The photo is then turned upright by its EXIF orientation
(``app.describe.orientation``), as map photos are.

Price: what a request costs (the unit the localize queue orders requests by, and what decides
whether it is light enough for the robot's turn) is the pixels it actually works on: the
larger of the photo at working size and of that photo prepared at the map's working width
(``app.describe.photo_prep``: a small photo is enlarged there), plus, for formats decoded
whole, a quarter of the full image. The prepared photo is bounded too: above VPR_MAX_PIXELS
it is refused (413) before anything is decoded.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import simplejpeg
from PIL import Image

from app.describe.extract import map_extract_config
from app.describe.orientation import exif_orientation, upright, upright_size
from app.describe.photo_prep import working_size as prepared_size
from app.errors import ImageTooLarge, InvalidImage
from app.features import to_gray

# PIL's default ImageFile.LOAD_TRUNCATED_IMAGES = False makes a truncated file an error on
# load(), never a partially grey picture; the tests check that it stays so.

FORMATS = {"JPEG", "MPO", "PNG", "BMP", "TIFF", "WEBP", "PPM", "GIF"}
READABLE = "JPEG, PNG, WebP, TIFF, BMP, GIF or PPM"  # FORMATS as a client reads them
DCT_FORMATS = {"JPEG", "MPO"}  # decoded reduced (1/8 .. 1) by libjpeg-turbo
# A progressive JPEG is decoded once per scan: camera files have 1 (baseline) to ~10 per
# picture, and a crafted one thousands, each a pass over the whole coefficient buffer.
MAX_JPEG_SCANS = 64
_PIL_GREY_MODES = ("L", "RGB", "RGBA", "P", "PA", "LA", "CMYK", "YCbCr", "1", "RGBX")


@dataclass(frozen=True)
class ImageHeader:
    """What an image's header declares: format, size in pixels as stored, and the EXIF
    orientation (1-8, 1: none) that turns it upright (nothing decoded)."""

    format: str
    width: int
    height: int
    orientation: int = 1


@dataclass(frozen=True)
class Photo:
    """A decoded upload at working size, upright.

    gray: (h, w) uint8 greyscale (ITU-R 601 luma), turned upright by the EXIF orientation;
    width, height: the size as sent, upright (as a viewer shows it); scale: (sx, sy) working
    pixels per sent pixel along x and y of the upright photo (1.0 when not reduced); format:
    the header's format name (JPEG, MPO, PNG...); orientation: the EXIF orientation applied.
    """

    gray: np.ndarray
    width: int
    height: int
    scale: tuple[float, float]
    format: str
    orientation: int = 1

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
            f"not a readable image ({len(data)} bytes); send a {READABLE} file"
        ) from exc
    width, height = img.size
    if width * height > max_pixels:
        raise ImageTooLarge(
            f"image is {width}x{height} = {width * height} pixels, above the limit of "
            f"{max_pixels} (VPR_MAX_PIXELS); send a smaller image"
        )
    if img.format not in FORMATS:
        raise InvalidImage(f"unsupported image format {img.format}; send a {READABLE} file")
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
    header = ImageHeader(str(img.format), int(width), int(height), exif_orientation(img))
    return img, header


def read_header(data: bytes, max_pixels: int) -> ImageHeader:
    """The format, declared size and orientation of an encoded image, checked; nothing is
    decoded. Raises InvalidImage and ImageTooLarge as ``decode_photo`` does before decoding.
    """
    return _open(data, max_pixels)[1]


def decode_cost(header: ImageHeader, max_side: int | None, working_width: int | None = None) -> int:
    """Pixels a request works on (module docstring, "Price"): the photo at working size or,
    when larger, prepared at ``working_width`` (the map's; None: as decoded), plus a quarter
    of the full image for formats decoded whole."""
    w, h = upright_size(*working_size(header.width, header.height, max_side), header.orientation)
    pw, ph = prepared_size(w, h, working_width)
    cost = max(w * h, pw * ph)
    if header.format in DCT_FORMATS:
        return cost
    return cost + header.width * header.height // 4


def work_cost(header: ImageHeader, max_side: int | None, max_pixels: int, ref_map: Any) -> int:
    """``decode_cost`` at ``ref_map``'s working width; ImageTooLarge (413) when the photo
    prepared at that width would be more than ``max_pixels`` (VPR_MAX_PIXELS holds after
    every resize, not only on the header)."""
    ww = map_extract_config(ref_map).working_width if ref_map is not None else None
    w, h = upright_size(*working_size(header.width, header.height, max_side), header.orientation)
    pw, ph = prepared_size(w, h, ww)
    if pw * ph > max_pixels:
        raise ImageTooLarge(
            f"image of {header.width}x{header.height} would be described at {pw}x{ph} = "
            f"{pw * ph} pixels (the map's working width {ww}), above the limit of "
            f"{max_pixels} (VPR_MAX_PIXELS); send a photo of a more usual shape"
        )
    return decode_cost(header, max_side, ww)


def damaged(fmt: str, exc: Exception) -> InvalidImage:
    """The error of a photo whose decoder failed, said once: cut short (the decoders'
    "truncated", "premature end") or else corrupt, with the decoder's own words."""
    said = str(exc).removeprefix("Corrupt JPEG data: ")
    if "truncated" in said.lower() or "premature end of jpeg file" in said.lower():
        return InvalidImage(f"{fmt} image is truncated: the file ends before its picture does; "
                            "send the whole file")  # fmt: skip
    return InvalidImage(f"{fmt} image is corrupt ({said}); send an undamaged file")


def _decode_jpeg(data: bytes, tw: int, th: int) -> np.ndarray:
    """(h, w) uint8 grey of a JPEG at the smallest DCT scale of at least (tw, th); strict:
    a truncated file, or data short of the rows its header declares, is an error."""
    try:
        out = simplejpeg.decode_jpeg(
            data, colorspace="GRAY", min_width=tw, min_height=th, strict=True
        )
    except ValueError as exc:
        raise damaged("JPEG", exc) from exc
    return np.ascontiguousarray(out.reshape(out.shape[0], out.shape[1]))


def _decode_whole(img: Image.Image, fmt: str) -> np.ndarray:
    try:
        img.load()  # the first frame of a multi-frame file
    except Exception as exc:
        raise damaged(fmt, exc) from exc
    gray: np.ndarray
    if img.mode in _PIL_GREY_MODES:
        gray = np.asarray(img if img.mode == "L" else img.convert("L"), dtype=np.uint8)
    else:
        gray = to_gray(np.asarray(img))  # 16-bit or float images: the features' dtype rule
    return gray


def decode_photo(data: bytes, max_pixels: int, max_side: int | None = None) -> Photo:
    """The photo at working size (longer side at most ``max_side``; None = as sent), upright.

    Raises InvalidImage (empty, not an image, truncated, unsupported format) and
    ImageTooLarge (declared width x height above ``max_pixels``; nothing decoded).
    """
    img, header = _open(data, max_pixels)
    width, height = header.width, header.height
    tw, th = working_size(width, height, max_side)
    if header.format in DCT_FORMATS:
        img.close()
        gray = _decode_jpeg(data, tw, th)
    else:
        gray = _decode_whole(img, header.format)
        img.close()
    if gray.shape != (th, tw):
        gray = cv2.resize(gray, (tw, th), interpolation=cv2.INTER_AREA)
    o = header.orientation
    gray = upright(gray, o)
    uw, uh = upright_size(width, height, o)
    scale = (gray.shape[1] / uw, gray.shape[0] / uh)
    return Photo(np.ascontiguousarray(gray), uw, uh, scale, header.format, o)


def decode_image(data: bytes, max_pixels: int, max_side: int | None = None) -> np.ndarray:
    """(H, W) uint8 greyscale of an encoded image (``decode_photo(...).gray``)."""
    return decode_photo(data, max_pixels, max_side).gray
