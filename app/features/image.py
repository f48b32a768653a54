"""Input images: validation and conversion to the 8-bit greyscale SURF runs on.

The dtype rule: ``uint8`` is used as is; ``bool`` maps False/True to 0/255; ``uint16`` is
scaled to 0..255 by dividing by 257 and rounding (so 65535 -> 255); other integer types must
already lie in 0..255; floating types must lie in [0, 1] and are multiplied by 255 and rounded.
Three channels are BGR and four BGRA (OpenCV's order), reduced like ``cv2.cvtColor``;
a trailing single channel is dropped.
"""

from __future__ import annotations

import cv2
import numpy as np

from app.errors import InvalidImage


def _to_uint8(image: np.ndarray) -> np.ndarray:
    """Apply the dtype rule of this module; values outside the allowed range raise."""
    kind = image.dtype.kind
    if image.dtype == np.uint8:
        return image
    if kind == "b":
        return image.astype(np.uint8) * np.uint8(255)
    if image.dtype == np.uint16:
        return ((image.astype(np.uint32) * 2 + 257) // 514).astype(np.uint8)
    if kind in "iu":
        low, high = int(image.min()), int(image.max())
        if low < 0 or high > 255:
            raise InvalidImage(
                f"{image.dtype} image has values in [{low}, {high}]; integer images other "
                "than uint16 must lie in 0..255 (convert to uint8 first)"
            )
        return image.astype(np.uint8)
    if kind == "f":
        if not np.isfinite(image).all():
            raise InvalidImage("image contains NaN or infinite values")
        lo_f, hi_f = float(image.min()), float(image.max())
        if lo_f < 0.0 or hi_f > 1.0:
            raise InvalidImage(
                f"floating image has values in [{lo_f:g}, {hi_f:g}]; floating images must lie "
                "in [0, 1] (or pass uint8 0..255)"
            )
        return np.rint(image * 255.0).astype(np.uint8)
    raise InvalidImage(f"unsupported image dtype {image.dtype}; pass uint8 greyscale or BGR")


def to_gray(image: np.ndarray) -> np.ndarray:
    """The (H, W) uint8 greyscale image SURF runs on, from (H, W), (H, W, 1|3|4) input.

    image: array of a dtype allowed by the module's dtype rule.
    Returns a C-contiguous (H, W) uint8 array. Raises ``InvalidImage`` (a ``ValueError``)
    for anything else: not an array, 1-D or 4-D, empty, NaN, bad channel count or range.
    """
    if not isinstance(image, np.ndarray):
        raise InvalidImage(f"image must be a numpy array, got {type(image).__name__}")
    if image.ndim not in (2, 3):
        raise InvalidImage(
            f"image must be 2-D (H, W) or 3-D (H, W, C), got {image.ndim}-D shape {image.shape}"
        )
    if image.size == 0:
        raise InvalidImage(f"image is empty (shape {image.shape})")
    if image.ndim == 3 and image.shape[2] not in (1, 3, 4):
        raise InvalidImage(
            f"image has {image.shape[2]} channels; use 1 (grey), 3 (BGR) or 4 (BGRA)"
        )
    gray = _to_uint8(image)
    if gray.ndim == 3:
        if gray.shape[2] == 1:
            gray = gray[:, :, 0]
        else:
            code = cv2.COLOR_BGR2GRAY if gray.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
            gray = cv2.cvtColor(np.ascontiguousarray(gray), code)
    return np.ascontiguousarray(gray)
