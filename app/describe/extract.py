"""Features of one photo: its local features (the detector of its ``ExtractConfig``), its
grey-level histogram and HOG, prepared as the map's photos are (many at once:
``app.describe.pool``).

The histogram is the 256-bin grey-level histogram normalised to sum 1 that the EMD backend
compares (Yasin et al., after Rubner et al. 1998).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from app.describe.config import DEFAULT_MAX_KEYPOINTS, ExtractConfig
from app.describe.global_desc import hog_descriptor
from app.describe.orientation import file_orientation, upright
from app.describe.photo_prep import prepare_gray, to_photo_pixels
from app.errors import InvalidImage, InvalidSource

# The per-keypoint arrays of ``app.features.Features``, in its field order; ImageFeatures
# carries them under the same names (plus the photo's histogram, HOG and size).
KEYPOINT_FIELDS = ("xy", "size", "angle", "response", "octave", "laplacian", "descriptors")


@dataclass(frozen=True)
class ImageFeatures:
    """SURF output of one photo plus its histogram and HOG.

    xy (N, 2) float32 OpenCV pixel coordinates of the photo (not of its working size); size
    (N,) float32 in those pixels; angle, response (N,) float32; octave (N,) int32; laplacian
    (N,) int8 (+1/-1); descriptors (N, D) float32 unit L2; histogram (256,) float32 summing
    to 1 (of the photo as given); width, height of the photo in pixels; hog (H,) float32 unit
    L2 of the prepared photo's thumbnail (``app.describe.global_desc``), None for features stored
    before it existed. Strongest first.
    """

    xy: np.ndarray
    size: np.ndarray
    angle: np.ndarray
    response: np.ndarray
    octave: np.ndarray
    laplacian: np.ndarray
    descriptors: np.ndarray
    histogram: np.ndarray
    width: int
    height: int
    hog: np.ndarray | None = None

    def keypoints(self) -> Any:
        """The keypoint arrays as ``app.features.Features``."""
        from app.features import Features

        return Features(**{k: getattr(self, k) for k in KEYPOINT_FIELDS})

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays by name (what a feature file stores)."""
        out = {f: getattr(self, f) for f in (*KEYPOINT_FIELDS, "histogram")}
        if self.hog is not None:
            out["hog"] = self.hog
        return out


def grey_histogram(gray: np.ndarray) -> np.ndarray:
    """(256,) float32 histogram of a (H, W) uint8 image, normalised to sum 1."""
    counts = np.bincount(gray.reshape(-1), minlength=256).astype(np.float64)
    return (counts / max(counts.sum(), 1.0)).astype(np.float32)


def read_gray(path: Path) -> np.ndarray:
    """(H, W) uint8 grey image of a file, turned upright by its EXIF orientation
    (``app.describe.orientation``); InvalidSource naming the file when unreadable."""
    from app.features import to_gray

    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)  # as stored: the tag is ours to apply
    if image is None:
        raise InvalidSource(f"image {Path(path).name!r} ({path}) cannot be read as an image")
    return upright(np.ascontiguousarray(to_gray(image)), file_orientation(path))


def describe_gray(
    gray: np.ndarray, config: ExtractConfig, max_keypoints: int | None = None
) -> ImageFeatures:
    """The local features of ``config``'s detector (``app.describe.config.DETECTORS``) on one
    grey image prepared as ``config`` says (``app.describe.photo_prep``), capped at
    ``max_keypoints`` (default the config's)."""
    if gray.ndim != 2 or gray.dtype != np.uint8 or gray.size == 0:
        raise InvalidImage(
            f"expected a non-empty (H, W) uint8 image, got {gray.shape} {gray.dtype}"
        )
    work, scale = prepare_gray(gray, config.working_width, config.clahe_clip)
    f = config.features.describe(work, config, max_keypoints or config.max_keypoints)
    n = len(f.xy)
    xy, size = to_photo_pixels(np.asarray(f.xy, np.float32).reshape(n, 2), f.size, scale)
    return ImageFeatures(
        xy=xy,
        size=size,
        angle=np.ascontiguousarray(f.angle, np.float32),
        response=np.ascontiguousarray(f.response, np.float32),
        octave=np.ascontiguousarray(f.octave, np.int32),
        laplacian=np.ascontiguousarray(f.laplacian, np.int8),
        descriptors=np.ascontiguousarray(f.descriptors, np.float32),
        histogram=grey_histogram(gray),
        width=int(gray.shape[1]),
        height=int(gray.shape[0]),
        hog=hog_descriptor(work),
    )


def map_extract_config(ref_map: Any) -> ExtractConfig:
    """The ``ExtractConfig`` a map's photos were described with (a map object without one,
    only its ``config`` SurfConfig, was described at each photo's own size, unprepared)."""
    config = getattr(ref_map, "extract_config", None)
    if isinstance(config, ExtractConfig):
        return config
    surf = ref_map.config
    return ExtractConfig(
        hessian_threshold=float(surf.hessian_threshold),
        max_keypoints=surf.max_keypoints or DEFAULT_MAX_KEYPOINTS,
        extended=bool(surf.extended),
        upright=bool(surf.upright),
    )


def describe_upload(
    ref_map: Any, gray: np.ndarray, max_keypoints: int | None = None
) -> ImageFeatures:
    """Features of a query photo prepared and described exactly as the map's photos were
    (``map_extract_config``), keeping its strongest ``max_keypoints`` (default the map's)."""
    return describe_gray(gray, map_extract_config(ref_map), max_keypoints)


def describe_file(path: Path, config: ExtractConfig) -> ImageFeatures:
    return describe_gray(read_gray(path), config)


def single_threaded() -> None:
    """One SURF thread in this process (a pool's worker, a cluster's): the pool already has
    one process per core, and numba's parallel kernels in every worker would run cores x
    workers threads on the cores, spinning against each other (docs/design-figures.md,
    "Threads"); OpenCV's (the XFeat network, resizes) likewise."""
    from app.features._jit import set_threads

    set_threads(1)
    cv2.setNumThreads(1)
