"""Result types of the SURF detector and descriptor.

Coordinates are OpenCV pixel coordinates: the centre of pixel (row r, column c) is (x=c, y=r).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_FIELDS = ("xy", "size", "angle", "response", "octave", "laplacian", "descriptors")


@dataclass(frozen=True)
class Features:
    """SURF keypoints and their descriptors, one row per keypoint.

    xy: (N, 2) float32 (x, y) positions, OpenCV pixel coordinates.
    size: (N,) float32 side of the Hessian box filter after scale interpolation, rounded
        (9, 15, 21, 27 in the first octave, doubling per octave); the scale is 1.2 * size / 9.
    angle: (N,) float32 dominant orientation in degrees in [0, 360); 270 when upright.
    response: (N,) float32 det of the box Hessian at the grid maximum (the thresholded value).
    octave: (N,) int32 octave index.
    laplacian: (N,) int8 sign of the trace of the Hessian, +1 or -1 (dark or bright blob).
    descriptors: (N, 64) or (N, 128) float32, each row of unit L2 norm.

    Rows from the detector come strongest first (OpenCV's order).
    """

    xy: np.ndarray
    size: np.ndarray
    angle: np.ndarray
    response: np.ndarray
    octave: np.ndarray
    laplacian: np.ndarray
    descriptors: np.ndarray

    def __post_init__(self) -> None:
        n = self.xy.shape[0]
        if self.xy.shape != (n, 2):
            raise ValueError(f"xy must have shape (N, 2), got {self.xy.shape}")
        for name in _FIELDS[1:6]:
            if getattr(self, name).shape != (n,):
                raise ValueError(f"{name} must have shape ({n},), got {getattr(self, name).shape}")
        if self.descriptors.ndim != 2 or self.descriptors.shape[0] != n:
            raise ValueError(f"descriptors must have shape ({n}, D), got {self.descriptors.shape}")

    def __len__(self) -> int:
        return int(self.xy.shape[0])

    @property
    def dim(self) -> int:
        """Descriptor length (64 or 128)."""
        return int(self.descriptors.shape[1])

    @classmethod
    def empty(cls, dim: int = 64) -> Features:
        """No keypoints: correctly shaped empty arrays."""
        return cls(
            xy=np.zeros((0, 2), np.float32),
            size=np.zeros(0, np.float32),
            angle=np.zeros(0, np.float32),
            response=np.zeros(0, np.float32),
            octave=np.zeros(0, np.int32),
            laplacian=np.zeros(0, np.int8),
            descriptors=np.zeros((0, dim), np.float32),
        )

    def take(self, index: np.ndarray | slice) -> Features:
        """The rows selected by ``index`` (boolean mask, integer indices or slice)."""
        return Features(**{name: getattr(self, name)[index] for name in _FIELDS})
