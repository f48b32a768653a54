"""A photo's EXIF orientation: how it is turned for display, applied as every viewer does.

Phone cameras store the sensor's pixels as read out and say in the EXIF tag Orientation
(0x0112, values 1-8) how to turn them for display; a photo taken upright in portrait is
stored landscape with orientation 6. Map photos and queries are both turned upright
(``upright``) before they are described, so a map photo and a query of the same place show
it the same way up whatever each file's tag. The tag is read from the file's header only
(``file_orientation``): JPEG, WebP and TIFF carry it there; a PNG's ``eXIf`` chunk counts when
it comes before the pixel data (where writers put it).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from PIL import Image

ORIENTATION_TAG = 0x0112
# the PIL transposition that turns stored pixels upright, per orientation value (EXIF 2.32)
_TRANSPOSE = {
    2: Image.Transpose.FLIP_LEFT_RIGHT,
    3: Image.Transpose.ROTATE_180,
    4: Image.Transpose.FLIP_TOP_BOTTOM,
    5: Image.Transpose.TRANSPOSE,
    6: Image.Transpose.ROTATE_270,
    7: Image.Transpose.TRANSVERSE,
    8: Image.Transpose.ROTATE_90,
}
SWAPS_AXES = frozenset({5, 6, 7, 8})  # width and height trade places


def exif_orientation(img: Image.Image) -> int:
    """The orientation (1-8; 1 when absent or invalid) of an opened, not yet decoded image."""
    if img.format == "PNG" and "exif" not in img.info:
        return 1  # PIL would decode the whole image to look for a later eXIf chunk
    try:
        value = int(img.getexif().get(ORIENTATION_TAG, 1))
    except Exception:  # noqa: BLE001 - a damaged EXIF block: shown as stored, like viewers do
        return 1
    return value if 1 <= value <= 8 else 1


def file_orientation(source: Path | str | bytes) -> int:
    """``exif_orientation`` of an image file or its bytes (1 when not a readable image)."""
    try:
        f = io.BytesIO(source) if isinstance(source, bytes) else open(source, "rb")  # noqa: SIM115
        with f, Image.open(f) as img:
            return exif_orientation(img)
    except Exception:  # noqa: BLE001 - the decoder that follows says what is wrong with it
        return 1


def upright(gray: np.ndarray, orientation: int) -> np.ndarray:
    """(H', W') uint8: a (H, W) uint8 image as stored, turned as ``orientation`` says."""
    method = _TRANSPOSE.get(int(orientation))
    if method is None:
        return gray
    return np.ascontiguousarray(np.asarray(Image.fromarray(gray).transpose(method)))


def upright_size(width: int, height: int, orientation: int) -> tuple[int, int]:
    """(width, height) of a stored width x height image once turned upright."""
    return (height, width) if orientation in SWAPS_AXES else (width, height)
