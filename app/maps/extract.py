"""Feature extraction for map photos: SURF (or XFeat) keypoints + descriptors and grey-level
histograms, one photo at a time (many at once: ``app.maps.extract_pool``).

The histogram is the 256-bin grey-level histogram normalised to sum 1 that the EMD backend
compares (Yasin et al., after Rubner et al. 1998).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from app.errors import InvalidImage, InvalidSource

# The paper preset's values, chosen for the service: ~1000 strongest keypoints keep a 478-photo
# map near 0.5 M descriptors (fast to load and to search) while leaving hundreds per photo for
# matching.
DEFAULT_HESSIAN = 400.0
DEFAULT_MAX_KEYPOINTS = 1000

# The per-keypoint arrays of ``app.features.Features``, in its field order; ImageFeatures
# carries them under the same names (plus the photo's histogram, HOG and size).
KEYPOINT_FIELDS = ("xy", "size", "angle", "response", "octave", "laplacian", "descriptors")

DETECTORS = ("surf", "xfeat")
AUTO_WIDTH = 0  # working_width to be chosen from the map's photos when it is built
RECOGNITION_WIDTH = 640  # working width of maps without full cameras (see resolve_working_width)


@dataclass(frozen=True)
class ExtractConfig:
    """How a map's photos are described; stored in the manifest so queries can match it.

    Every photo of the map, and every query against it, is prepared the same way before SURF
    (``app.maps.photo_prep``): resized to ``working_width`` pixels (None keeps each photo's
    own size; ``AUTO_WIDTH`` is resolved when the map is built, ``resolve_working_width``),
    then, with ``clahe_clip`` > 0, contrast-limited adaptive histogram equalisation (Zuiderveld
    1994; 8x8 tiles) so that dark and flat photos still pass a fixed Hessian threshold.
    Keypoints are stored in pixels of the photo itself, whatever its working size.
    upright: U-SURF (Bay et al. 2008, sec. 4.1), for cameras that do not roll.
    preset: the name of the preset these values started from (``PRESETS``).
    detector: ``surf`` (ours, ``app.features``) or ``xfeat`` (the learned features of
    ``app.features.xfeat``: 64-D too, so everything after extraction is shared; the SURF
    settings then do not apply, ``max_keypoints`` does).
    """

    hessian_threshold: float = DEFAULT_HESSIAN
    max_keypoints: int = DEFAULT_MAX_KEYPOINTS
    extended: bool = False  # 128-D descriptors instead of 64-D
    upright: bool = False
    clahe_clip: float = 0.0
    working_width: int | None = None
    preset: str = "paper"
    detector: str = "surf"

    def __post_init__(self) -> None:
        if self.detector not in DETECTORS:
            raise ValueError(
                f"detector must be one of {', '.join(DETECTORS)}, got {self.detector!r}"
            )
        if self.detector == "xfeat" and self.extended:
            raise ValueError("xfeat descriptors are 64-D: extended does not apply")
        w = self.working_width
        if w is not None and (isinstance(w, bool) or not isinstance(w, int) or w < 0):
            raise ValueError(f"working_width must be None or an integer >= 0, got {w!r}")
        if w is not None and 0 < w < 32:
            raise ValueError(f"working_width must be at least 32 pixels, got {w}")
        c = self.clahe_clip
        if isinstance(c, bool) or not isinstance(c, (int, float)) or not 0 <= c <= 100:
            raise ValueError(f"clahe_clip must be a number in [0, 100] (0 = off), got {c!r}")

    def surf_config(self) -> Any:
        """The ``app.features.SurfConfig`` with these values."""
        from app.features import SurfConfig

        return SurfConfig(
            hessian_threshold=self.hessian_threshold,
            max_keypoints=self.max_keypoints,
            extended=self.extended,
            upright=self.upright,
        )

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @staticmethod
    def from_json(d: dict[str, Any]) -> ExtractConfig:
        """The config of a manifest; keys it lacks (older maps) take the paper's values."""
        names = {f.name for f in dataclasses.fields(ExtractConfig)}
        return ExtractConfig(**{k: v for k, v in d.items() if k in names})


# Named presets (as hloc's extractor confs). "paper": the seed paper's SURF on each photo at
# its own size. "robust": what held on real photos by day and by night (measured on the
# GardensPoint dev half, README.md "Place recognition"): a common working width (night and
# day photos then show the scene at one scale), CLAHE (clip 2), upright SURF at Hessian 100
# (more of a dark photo described; the orientation is unstable on noisy night photos, and a
# robot's camera does not roll), the strongest 1000 per photo. "xfeat": the learned features
# (``app.features.xfeat``) at the same working width, the strongest 1000, no CLAHE (the
# network normalises its input itself): what holds at night (README.md, "Place recognition").
PRESETS: dict[str, ExtractConfig] = {
    "paper": ExtractConfig(),
    "robust": ExtractConfig(
        hessian_threshold=100.0,
        max_keypoints=1000,
        upright=True,
        clahe_clip=2.0,
        working_width=AUTO_WIDTH,
        preset="robust",
    ),
    "xfeat": ExtractConfig(
        max_keypoints=1000,
        working_width=AUTO_WIDTH,
        preset="xfeat",
        detector="xfeat",
    ),
}
DEFAULT_PRESET = "robust"  # of `map build`; the embedded default map names its own values


def preset_config(name: str) -> ExtractConfig:
    """The preset called ``name``; ValueError listing the valid names otherwise."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; valid presets: {', '.join(PRESETS)}")
    return PRESETS[name]


def resolve_working_width(
    config: ExtractConfig, widths: Sequence[int], full_cameras: int
) -> ExtractConfig:
    """``config`` with an ``AUTO_WIDTH`` working width chosen for a map of photos ``widths``
    of which ``full_cameras`` have intrinsics and orientation.

    A map whose photos have full cameras is built for the 6-DoF pose, whose error grows with
    the pixel size (PnP's reprojection residuals are in pixels): it keeps its photos' own
    (median) width. Otherwise the map serves place recognition, described at
    ``RECOGNITION_WIDTH`` (640 px, VGA: the scale of the place-recognition benchmarks' photos,
    and the width at which a 640-pixel night frame and a 960-pixel day photo of the same
    place agree; photos narrower than that are not enlarged). Queries are then resized to
    the map's width, so both sides see the scene at one scale.
    """
    if config.working_width != AUTO_WIDTH:
        return config
    native = int(np.median(np.asarray(widths, np.int64))) if len(widths) else RECOGNITION_WIDTH
    width = native if full_cameras >= 2 else min(native, RECOGNITION_WIDTH)
    return dataclasses.replace(config, working_width=max(32, width))


@dataclass(frozen=True)
class ImageFeatures:
    """SURF output of one photo plus its histogram and HOG.

    xy (N, 2) float32 OpenCV pixel coordinates of the photo (not of its working size); size
    (N,) float32 in those pixels; angle, response (N,) float32; octave (N,) int32; laplacian
    (N,) int8 (+1/-1); descriptors (N, D) float32 unit L2; histogram (256,) float32 summing
    to 1 (of the photo as given); width, height of the photo in pixels; hog (H,) float32 unit
    L2 of the prepared photo's thumbnail (``app.maps.global_desc``), None for features stored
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
    """(H, W) uint8 grey image of a file; InvalidSource naming the file when unreadable."""
    from app.features import to_gray

    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InvalidSource(f"image {Path(path).name!r} ({path}) cannot be read as an image")
    return np.ascontiguousarray(to_gray(image))


def describe_gray(
    gray: np.ndarray, config: ExtractConfig, max_keypoints: int | None = None
) -> ImageFeatures:
    """SURF (``app.features.detect_and_describe``) or XFeat, as ``config.detector`` says, on
    one grey image prepared as ``config`` says (``app.maps.photo_prep``), capped at
    ``max_keypoints`` (default the config's)."""
    from app.features import detect_and_describe
    from app.maps.global_desc import hog_descriptor
    from app.maps.photo_prep import prepare_gray, to_photo_pixels

    if gray.ndim != 2 or gray.dtype != np.uint8 or gray.size == 0:
        raise InvalidImage(
            f"expected a non-empty (H, W) uint8 image, got {gray.shape} {gray.dtype}"
        )
    work, scale = prepare_gray(gray, config.working_width, config.clahe_clip)
    if config.detector == "xfeat":
        from app.features.xfeat import detect_and_describe_xfeat

        f = detect_and_describe_xfeat(work, max_keypoints or config.max_keypoints)
    else:
        surf = config.surf_config()
        if max_keypoints is not None:
            surf = dataclasses.replace(surf, max_keypoints=max_keypoints)
        f = detect_and_describe(work, surf)  # capped at max_keypoints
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
