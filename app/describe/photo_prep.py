"""How a photo is prepared before SURF: its working width and contrast equalisation.

Map photos and queries go through the same two steps (``ExtractConfig.working_width``,
``clahe_clip``): a resize to the map's working width (area averaging when shrinking, bilinear
when enlarging; the height keeps the aspect ratio, up to ``TALLEST`` working widths), then
CLAHE, contrast-limited adaptive histogram equalisation over 8x8 tiles (Zuiderveld 1994),
which lifts dark regions of a night photo above a fixed Hessian threshold. Keypoints found on
the prepared image are carried back to pixels of the photo itself (``to_photo_pixels``), so
that intrinsics, stored sizes and everything downstream keep meaning pixels of the photo.
"""

from __future__ import annotations

import cv2
import numpy as np

CLAHE_TILES = (8, 8)
# A photo is resized to the working width, but never to more than this many working widths
# in height: a 1 x 128 strip would otherwise become 640 x 81920 (52 MP) before SURF. Every
# camera and phone frame (portrait 9:16 is 1.8) is well inside; a taller photo is resized to
# this height instead, so its pixels at work stay below 2.5 x working width squared.
TALLEST = 2.5


def working_size(width: int, height: int, working_width: int | None) -> tuple[int, int]:
    """(width, height) of a width x height photo at ``working_width`` (None or 0: its own),
    at most ``TALLEST`` working widths high."""
    if not working_width or working_width == width:
        return int(width), int(height)
    s = min(working_width / width, TALLEST * working_width / height)
    return max(1, round(width * s)), max(1, round(height * s))


def prepare_gray(
    gray: np.ndarray, working_width: int | None, clahe_clip: float
) -> tuple[np.ndarray, tuple[float, float]]:
    """(prepared (h, w) uint8, (sx, sy) photo pixels per working pixel) of a (H, W) uint8
    photo: resized to ``working_width`` (None or 0 keeps it), then CLAHE when clip > 0."""
    h, w = gray.shape
    ww, hh = working_size(w, h, working_width)
    work = gray
    if (ww, hh) != (w, h):
        interp = cv2.INTER_AREA if ww < w else cv2.INTER_LINEAR
        work = cv2.resize(gray, (ww, hh), interpolation=interp)
    if clahe_clip > 0:
        work = cv2.createCLAHE(clipLimit=float(clahe_clip), tileGridSize=CLAHE_TILES).apply(work)
    return np.ascontiguousarray(work), (w / ww, h / hh)


def to_photo_pixels(
    xy: np.ndarray, size: np.ndarray, scale: tuple[float, float]
) -> tuple[np.ndarray, np.ndarray]:
    """(xy (N, 2), size (N,)) float32 of keypoints of the prepared image in photo pixels.

    Pixel centres are at integers in both images, so a working pixel x covers photo pixels
    around (x + 0.5) * sx - 0.5.
    """
    sx, sy = scale
    xy = np.asarray(xy, np.float32).reshape(-1, 2)
    size = np.asarray(size, np.float32).reshape(-1)
    if sx == 1.0 and sy == 1.0:
        return np.ascontiguousarray(xy), np.ascontiguousarray(size)
    out = (xy + 0.5) * np.array([sx, sy], np.float32) - 0.5
    return np.ascontiguousarray(out, np.float32), (size * np.float32(sx)).astype(np.float32)


def to_working_pixels(xy: np.ndarray, photo_width: int, working_width: int | None) -> np.ndarray:
    """(N, 2) float64 photo pixels of a photo ``photo_width`` wide at the working width
    (the frame in which two photos of different sizes share one pixel scale)."""
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    if not working_width or working_width == photo_width:
        return xy
    s = working_width / photo_width
    return (xy + 0.5) * s - 0.5
