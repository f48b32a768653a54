"""Pinhole cameras of reference photos: intrinsics, pose, projection and epipolar geometry.

Conventions (the project's, see ``app.maps.model``): R is camera-to-world (its columns are
the camera axes in world coordinates, OpenCV axes x right, y down, z forward), C the camera
centre; a world point X is seen at depth z and pixel u with  z [u, 1] = K R^T (X - C); pixel
coordinates are OpenCV's (pixel centres at integers).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Camera:
    """A pinhole camera: K (3, 3) pixels, R (3, 3) camera-to-world, C (3,) centre, float64."""

    K: np.ndarray
    R: np.ndarray
    C: np.ndarray

    @property
    def axis(self) -> np.ndarray:
        """(3,) optical axis (camera z) in world coordinates."""
        return self.R[:, 2]


def intrinsics_matrix(k: np.ndarray) -> np.ndarray:
    """(3, 3) float64 K of intrinsics (4,) fx, fy, cx, cy."""
    fx, fy, cx, cy = (float(v) for v in np.asarray(k, np.float64).reshape(4))
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def camera_of(
    intrinsics: np.ndarray | None, orientation: np.ndarray | None, position: np.ndarray
) -> Camera | None:
    """The full camera of a photo (intrinsics (4,), quaternion qw..qz (4,), centre (3,)),
    or None when its intrinsics or its orientation are unknown."""
    if intrinsics is None or orientation is None:
        return None
    from app.rotations import matrix_from_quaternion

    q = np.asarray(orientation, np.float64)
    R = matrix_from_quaternion(q / np.linalg.norm(q))
    return Camera(intrinsics_matrix(intrinsics), R, np.asarray(position, np.float64).copy())


def scale_intrinsics(k: np.ndarray, scale: float | tuple[float, float]) -> np.ndarray:
    """(4,) intrinsics of a photo resized by ``scale``: one factor, or (sx, sy) per axis.

    Pixel centres sit at integers, so a pixel coordinate maps as x' = s (x + 0.5) - 0.5:
    fx' = sx fx and cx' = sx (cx + 0.5) - 0.5 (likewise fy, cy with sy).
    """
    fx, fy, cx, cy = (float(v) for v in np.asarray(k, np.float64).reshape(4))
    sx, sy = (float(scale), float(scale)) if np.isscalar(scale) else map(float, scale)  # type: ignore[arg-type]
    return np.array([sx * fx, sy * fy, sx * (cx + 0.5) - 0.5, sy * (cy + 0.5) - 0.5])


def project(cam: Camera, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (N, 2) and depths (N,) of world points X (N, 3): z [u, 1] = K R^T (X - C)."""
    xc = (np.asarray(X, np.float64) - cam.C) @ cam.R  # rows are R^T (X - C)
    uv = xc @ cam.K.T
    with np.errstate(divide="ignore", invalid="ignore"):
        return uv[:, :2] / uv[:, 2:3], xc[:, 2]


def fundamental(a: Camera, b: Camera) -> np.ndarray:
    """(3, 3) F with x_b^T F x_a = 0 for homogeneous pixels of one world point (Hartley &
    Zisserman 2004, eq. 9.2): camera b sees a's ray at R_b^T (C_a - C_b) + R_b^T R_a x_a,
    so the essential matrix is [t]_x R_ba."""
    R_ba = b.R.T @ a.R
    t = b.R.T @ (a.C - b.C)
    tx = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    return np.linalg.inv(b.K).T @ (tx @ R_ba) @ np.linalg.inv(a.K)
