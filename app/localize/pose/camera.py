"""The query photo's camera: given with the request, or the map's own camera.

Intrinsics are (fx, fy, cx, cy) in OpenCV pixels of a photo (pixel centres at integers). The
map's camera is the one (the same intrinsics at the same photo size) that most of the
references with a camera share, more than half of them: a photo added without a camera, or
with a phone's, does not take the map's away. It is lent to queries without one, scaled to
the query's size (a robot's camera that took the map's photos and now sends a resized
frame); a query of another aspect ratio gets none. The photo the
service works on may be smaller than the upload: ``to_working_size`` carries intrinsics given
in upload pixels over to it.
"""

from __future__ import annotations

import math

import numpy as np

from app.maps.cameras import intrinsics_matrix, scale_intrinsics
from app.maps.model import ReferenceMap

ASPECT_TOLERANCE = 0.01  # relative difference of width/height ratios still "the same camera"


def check_intrinsics(values: tuple[float | None, ...]) -> np.ndarray | None:
    """(4,) float64 fx, fy, cx, cy, or None when all four are None.

    Raises ValueError (HTTP 422) when only some are given, one is not finite, or a focal
    length is not positive.
    """
    if all(v is None for v in values):
        return None
    names = ("fx", "fy", "cx", "cy")
    if len(values) != 4 or any(v is None for v in values):
        missing = [n for n, v in zip(names, values, strict=False) if v is None]
        raise ValueError(
            f"intrinsics need all four of fx, fy, cx, cy (or none); missing {', '.join(missing)}"
        )
    k = np.array(values, np.float64)
    for n, v in zip(names, k, strict=True):
        if not math.isfinite(v):
            raise ValueError(f"{n} must be a finite number of pixels, got {v}")
    if k[0] <= 0 or k[1] <= 0:
        raise ValueError(f"focal lengths fx, fy must be > 0 pixels, got {k[0]:g}, {k[1]:g}")
    return k


def to_working_size(
    k: np.ndarray, upload_size: tuple[int, int], working_size: tuple[int, int]
) -> np.ndarray:
    """(4,) intrinsics of the upload's camera in pixels of the (resized) working photo.

    Sizes are (width, height); each axis scales by working / upload size along it.
    """
    if tuple(upload_size) == tuple(working_size):
        return np.asarray(k, np.float64).copy()
    sx, sy = (w / u for w, u in zip(working_size, upload_size, strict=True))
    return scale_intrinsics(k, (sx, sy))


def shared_camera(ref_map: ReferenceMap) -> tuple[np.ndarray, tuple[int, int]] | None:
    """(intrinsics (4,), (width, height)) of the map's camera: shared by more than half of
    the references that have intrinsics (those without one do not count), else None."""
    cameras: list[tuple[np.ndarray, tuple[int, int]]] = []
    counts: list[int] = []
    for i in np.asarray(ref_map.image_ids):
        rec = ref_map.image(int(i))
        if rec.intrinsics is None:
            continue
        size = (int(rec.width), int(rec.height))
        same = (
            n
            for n, (k, seen) in enumerate(cameras)
            if size == seen and np.allclose(rec.intrinsics, k, rtol=1e-6, atol=1e-6)
        )
        n = next(same, len(cameras))
        if n == len(cameras):
            cameras.append((np.asarray(rec.intrinsics, np.float64), size))
            counts.append(0)
        counts[n] += 1
    if not counts or 2 * max(counts) <= sum(counts):
        return None
    return cameras[int(np.argmax(counts))]


def query_camera(
    ref_map: ReferenceMap,
    image_size: tuple[int, int],
    given: np.ndarray | None,
    shared: tuple[np.ndarray, tuple[int, int]] | None,
) -> tuple[np.ndarray | None, str | None]:
    """(K (3, 3) of the query photo or None, the reason there is none).

    image_size: (width, height) of the photo as localized; given: its intrinsics (4,) in
    those pixels, or None to use ``shared`` (``shared_camera`` of the map) scaled to it.
    """
    if given is not None:
        return intrinsics_matrix(given), None
    if shared is None:
        return None, (
            "no camera intrinsics: pass fx, fy, cx, cy (no camera is shared by most of the map's "
            "references that have one)"
        )
    k, (w, h) = shared
    width, height = image_size
    if abs((width / height) / (w / h) - 1.0) > ASPECT_TOLERANCE:
        return None, (
            f"the photo's aspect ratio ({width}x{height}) differs from the map camera's "
            f"({w}x{h}); pass fx, fy, cx, cy"
        )
    return intrinsics_matrix(scale_intrinsics(k, width / w)), None
