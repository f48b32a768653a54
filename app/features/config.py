"""SURF parameters, with the names and defaults of OpenCV's ``SURF_create`` (Bay et al. 2008)."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class SurfConfig:
    """Settings of the detector and descriptor; invalid values raise ``ValueError``.

    hessian_threshold: keep maxima whose box-filter det(H) (Bay et al. 2008, eq. 3, with box
        lobes as means over 0..255 pixels) exceeds this; larger gives fewer, stronger points.
    n_octaves: number of octaves; octave o uses filter sizes (9 + 6 l) * 2**o, step 2**o.
    n_octave_layers: layers per octave searched for maxima (two more are computed around them).
    extended: 128-d descriptor (sums split by the sign of the other derivative) instead of 64-d.
    upright: U-SURF, no orientation assignment; every angle is 270 degrees (OpenCV's convention).
    max_keypoints: keep only the strongest N by response (None keeps all).
    """

    hessian_threshold: float = 100.0
    n_octaves: int = 4
    n_octave_layers: int = 3
    extended: bool = False
    upright: bool = False
    max_keypoints: int | None = None

    def __post_init__(self) -> None:
        t = self.hessian_threshold
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t) or t < 0:
            raise ValueError(f"hessian_threshold must be a finite number >= 0, got {t!r}")
        for name, low, high in (("n_octaves", 1, 10), ("n_octave_layers", 1, 10)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
                raise ValueError(f"{name} must be an integer in [{low}, {high}], got {value!r}")
        for name in ("extended", "upright"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be True or False, got {getattr(self, name)!r}")
        n = self.max_keypoints
        if n is not None and (isinstance(n, bool) or not isinstance(n, int) or n < 1):
            raise ValueError(f"max_keypoints must be None or an integer >= 1, got {n!r}")

    @property
    def descriptor_size(self) -> int:
        """Length of one descriptor: 128 when extended, else 64."""
        return 128 if self.extended else 64
