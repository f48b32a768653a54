"""How a map's photos are described: the detectors, the extraction config and its presets.

One table of detectors (``DETECTORS``: what each is and how it describes a prepared photo)
and one of named presets (``PRESETS``, as hloc's extractor confs). A new detector is a module
in ``app.features`` plus an entry in each table here, and its recognition settings in
``app.localize.place.settings.RECOGNITION``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

# The paper preset's values, chosen for the service: ~1000 strongest keypoints keep a 478-photo
# map near 0.5 M descriptors (fast to load and to search) while leaving hundreds per photo for
# matching.
DEFAULT_HESSIAN = 400.0
DEFAULT_MAX_KEYPOINTS = 1000

AUTO_WIDTH = 0  # working_width to be chosen from the map's photos when it is built
RECOGNITION_WIDTH = 640  # working width of maps without full cameras (see resolve_working_width)


def _surf(work: np.ndarray, config: ExtractConfig, max_keypoints: int) -> Any:
    from app.features import detect_and_describe

    surf = dataclasses.replace(config.surf_config(), max_keypoints=max_keypoints)
    return detect_and_describe(work, surf)  # capped at max_keypoints


def _xfeat(work: np.ndarray, config: ExtractConfig, max_keypoints: int) -> Any:
    from app.features.xfeat import detect_and_describe_xfeat

    return detect_and_describe_xfeat(work, max_keypoints)


@dataclass(frozen=True)
class Detector:
    """A detector of local features: how it describes a prepared (h, w) uint8 photo, and what
    it has.

    describe(work, config, max_keypoints) -> ``app.features.Features``, strongest first, in
    pixels of ``work``; scale: its keypoints have a size (the zoom step reads it; without
    one it reads their spread); surf_settings: the SURF flags of ``ExtractConfig`` apply
    (Hessian threshold, extended, upright); otherwise only ``max_keypoints`` does.
    """

    describe: Callable[[np.ndarray, ExtractConfig, int], Any]
    scale: bool
    surf_settings: bool


DETECTORS: dict[str, Detector] = {
    # ours, Bay et al. 2008 (``app.features``)
    "surf": Detector(_surf, scale=True, surf_settings=True),
    # Potje et al. 2024, run by OpenCV's DNN module (``app.features.xfeat``): 64-D like SURF's,
    # so everything after extraction is shared
    "xfeat": Detector(_xfeat, scale=False, surf_settings=False),
}


@dataclass(frozen=True)
class ExtractConfig:
    """How a map's photos are described; stored in the manifest so queries can match it.

    Every photo of the map, and every query against it, is prepared the same way before SURF
    (``app.describe.photo_prep``): resized to ``working_width`` pixels (None keeps each photo's
    own size; ``AUTO_WIDTH`` is resolved when the map is built, ``resolve_working_width``),
    then, with ``clahe_clip`` > 0, contrast-limited adaptive histogram equalisation (Zuiderveld
    1994; 8x8 tiles) so that dark and flat photos still pass a fixed Hessian threshold.
    Keypoints are stored in pixels of the photo itself, whatever its working size.
    upright: U-SURF (Bay et al. 2008, sec. 4.1), for cameras that do not roll.
    preset: the name of the preset these values started from (``PRESETS``).
    detector: a name of ``DETECTORS``; the SURF settings apply only to detectors that have
    them, ``max_keypoints`` to all.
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
        if self.extended and not DETECTORS[self.detector].surf_settings:
            raise ValueError(f"{self.detector} descriptors are 64-D: extended does not apply")
        w = self.working_width
        if w is not None and (isinstance(w, bool) or not isinstance(w, int) or w < 0):
            raise ValueError(f"working_width must be None or an integer >= 0, got {w!r}")
        if w is not None and 0 < w < 32:
            raise ValueError(f"working_width must be at least 32 pixels, got {w}")
        c = self.clahe_clip
        if isinstance(c, bool) or not isinstance(c, (int, float)) or not 0 <= c <= 100:
            raise ValueError(f"clahe_clip must be a number in [0, 100] (0 = off), got {c!r}")

    @property
    def features(self) -> Detector:
        """The detector's entry of ``DETECTORS``."""
        return DETECTORS[self.detector]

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


# Named presets. "paper": the seed paper's SURF on each photo at its own size. "robust": what
# held on real photos by day and by night (docs/place-recognition.md): a common working
# width (night and day photos then show the scene at one scale), CLAHE (clip 2), upright SURF
# at Hessian 100 (more of a dark photo described; the orientation is unstable on noisy night
# photos, and a robot's camera does not roll), the strongest 1000 per photo. "xfeat": the
# learned features at the same working width, the strongest 1000, no CLAHE (the network
# normalises its input itself): what holds at night.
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

    The floor is ``RECOGNITION_WIDTH`` (640 px, VGA: the scale of the place-recognition
    benchmarks' photos, and the width at which a 640-pixel night frame and a 960-pixel day
    photo of the same place agree), or the widest photo when every photo is narrower (photos
    are not all enlarged past what any of them has). The floor is set by the widest photo, not
    by the typical one: a map's photos come from several cameras, and thumbnails among them,
    however many, must not shrink the others (a median set by a majority of 64-pixel
    thumbnails once described a whole map at 64 px and it recognised nothing). A map whose
    photos have full cameras is built for the 6-DoF pose, whose error grows with the pixel
    size (PnP's residuals are in pixels): it keeps its photos' own (median) width when that
    is above the floor. Queries are resized to the map's width, so both sides see the scene
    at one scale; ``narrow_photos_warning`` says when photos lie far below it.
    """
    if config.working_width != AUTO_WIDTH:
        return config
    w = np.asarray(widths, np.int64)
    if not len(w):
        return dataclasses.replace(config, working_width=RECOGNITION_WIDTH)
    width = min(int(w.max()), RECOGNITION_WIDTH)
    if full_cameras >= 2:
        width = max(width, int(np.median(w)))
    return dataclasses.replace(config, working_width=max(32, width))


# A photo this many times narrower than the map's working width is enlarged so much that its
# features say little (blur, no fine texture): the map's builder is told.
NARROW_FACTOR = 2.0


def narrow_photos_warning(widths: Sequence[int], working_width: int | None) -> str | None:
    """A warning naming how many photos are more than ``NARROW_FACTOR`` times narrower than
    the working width (enlarged that much before description), or None."""
    w = np.asarray(widths, np.int64)
    if not working_width or not len(w):
        return None
    narrow = w[w * NARROW_FACTOR < working_width]
    if not len(narrow):
        return None
    return (
        f"{len(narrow)} of {len(w)} photos are narrower than {working_width / NARROW_FACTOR:g} "
        f"px (the narrowest {int(narrow.min())} px): they are enlarged to the map's working "
        f"width {working_width} px and give few, blurred features; use larger originals, or "
        "build them into a map of their own (--working-width)"
    )
