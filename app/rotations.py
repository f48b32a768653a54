"""Rotations, once for the whole project: quaternions (qw, qx, qy, qz) and 3x3 matrices.

The project's convention: an orientation is the camera-to-world rotation; a quaternion is
written scalar first and kept with qw >= 0 (q and -q are the same rotation).
"""

from __future__ import annotations

import numpy as np


def quaternion_from_matrix(R: np.ndarray) -> np.ndarray:
    """(4,) float64 unit quaternion qw, qx, qy, qz (qw >= 0) of a 3x3 rotation matrix."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(np.asarray(R, np.float64)).as_quat()
    q = np.array([w, x, y, z], np.float64)
    return q if q[0] >= 0 else -q


def matrix_from_quaternion(q: np.ndarray) -> np.ndarray:
    """(3, 3) float64 rotation of a quaternion qw, qx, qy, qz (normalised first)."""
    from scipy.spatial.transform import Rotation

    w, x, y, z = np.asarray(q, np.float64)
    return Rotation.from_quat([x, y, z, w]).as_matrix()


def rotation_angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """Angle (degrees) of the rotation Ra^T Rb. Uses |Ra - Rb|_F = 2 sqrt(2) sin(angle / 2),
    which keeps small angles exact (the arccos of the trace loses them below ~0.01 deg)."""
    f = float(np.linalg.norm(np.asarray(Ra) - np.asarray(Rb))) / (2.0 * np.sqrt(2.0))
    return float(np.degrees(2.0 * np.arcsin(min(f, 1.0))))


def rotation_vector(R: np.ndarray) -> np.ndarray:
    """(3,) float64 axis times angle (radians) of a 3x3 rotation: the w of R = exp([w]x),
    exact for small angles (no arccos)."""
    from scipy.spatial.transform import Rotation

    return np.asarray(Rotation.from_matrix(np.asarray(R, np.float64)).as_rotvec(), np.float64)
