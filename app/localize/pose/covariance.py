"""The covariance of a PnP pose, in the form a robot's localization stack takes.

Order and units (REP 103, ``geometry_msgs/PoseWithCovariance``): x, y, z of the camera
centre in the map frame (map units), then rotation about the map's X, Y, Z axes (radians).
The rotation part is a small rotation of the camera frame expressed in the map frame: the
true camera-to-map rotation is R = exp([w]x) R0 with w (3,) in map axes, R0 the answer's.

First-order propagation (Hartley & Zisserman 2004, section 5.2): with J (2N, 6) the
derivative of the N inliers' pixels with respect to OpenCV's world-to-camera (rvec, tvec)
(``cv2.projectPoints``), and the reprojection noise measured on the residuals e,
sigma^2 = sum(e^2) / (2N - 6), the covariance of (rvec, tvec) is sigma^2 (J^T J)^-1. It is
carried to (C, w) with the Jacobian G of C = -R^T t and of the rotation perturbation:
R_wc(r + d) ~ exp([Jl(r) d]x) R_wc(r) (Jl the left Jacobian of SO(3)) gives
w = -R_cw Jl(r) dr and dC = [C]x R_cw Jl(r) dr - R_cw dt.

Inlier residuals understate the error of the pose: RANSAC keeps the consistent points, and
the errors of the map's 3D points and of its references' cameras are shared by many inliers,
so they do not average out as 1/N. The inliers are worth fewer independent observations than
their number: with c the calibrated inflation per inlier, the covariance of N inliers is
(1 + c N) times the propagated one (N independent inliers at most worth 1/c), for the
position and the orientation parts each (``inflate``; c calibrated on the map's own photos,
``app.localize.pose.calibration``).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from app.rotations import rotation_vector

DOF = 6
# Inflation per inlier (position, orientation) of a map without its own calibration: the
# largest measured on the maps of docs/pose.md, "Pose covariance", rounded up.
DEFAULT_INFLATION = (0.08, 0.08)


def skew(v: np.ndarray) -> np.ndarray:
    """(3, 3) [v]x, the cross-product matrix of (3,) v."""
    x, y, z = (float(a) for a in np.asarray(v, np.float64).reshape(3))
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def left_jacobian(phi: np.ndarray) -> np.ndarray:
    """(3, 3) left Jacobian of SO(3) at the rotation vector phi (3,):
    exp(phi + d) ~ exp(Jl(phi) d) exp(phi)."""
    phi = np.asarray(phi, np.float64).reshape(3)
    theta = float(np.linalg.norm(phi))
    S = skew(phi)
    if theta < 1e-8:
        return np.eye(3) + 0.5 * S
    a = (1.0 - np.cos(theta)) / theta**2
    b = (theta - np.sin(theta)) / theta**3
    return np.eye(3) + a * S + b * (S @ S)


def rvec_tvec_covariance(
    X: np.ndarray, xy: np.ndarray, K: np.ndarray, rvec: np.ndarray, tvec: np.ndarray
) -> tuple[np.ndarray, float]:
    """((6, 6) covariance of (rvec, tvec), sigma (pixels)) of a pose from its inliers: world
    points X (N, 3) seen at pixels xy (N, 2), K (3, 3), OpenCV's world-to-camera rvec, tvec.

    sigma^2 = sum of squared residuals / (2N - 6), the unbiased estimate of the per-axis
    pixel noise with 6 parameters fitted. Raises ValueError with fewer than 4 points.
    """
    n = len(X)
    if n < 4:
        raise ValueError(f"a pose covariance needs at least 4 points, got {n}")
    X = np.ascontiguousarray(X, np.float64).reshape(-1, 1, 3)
    proj, jac = cv2.projectPoints(X, rvec, tvec, K, None)
    r = proj.reshape(-1, 2) - np.asarray(xy, np.float64).reshape(-1, 2)
    sigma2 = float(np.sum(r**2)) / (2 * n - DOF)
    J = jac[:, :DOF]  # rows: u, v of each point; columns: rvec (3), tvec (3), then intrinsics
    info = J.T @ J
    cov = sigma2 * np.linalg.pinv(info, hermitian=True)
    return 0.5 * (cov + cov.T), float(np.sqrt(sigma2))


def to_map_frame(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    """(6, 6) Jacobian G of (C, w) with respect to (rvec, tvec) (module docstring)."""
    r = np.asarray(rvec, np.float64).reshape(3)
    t = np.asarray(tvec, np.float64).reshape(3)
    R_wc, _ = cv2.Rodrigues(r)
    R_cw = R_wc.T
    C = -R_cw @ t
    A = R_cw @ left_jacobian(r)
    G = np.zeros((DOF, DOF))
    G[:3, :3] = skew(C) @ A
    G[:3, 3:] = -R_cw
    G[3:, :3] = -A
    return G


def pose_covariance(
    X: np.ndarray, xy: np.ndarray, K: np.ndarray, rvec: np.ndarray, tvec: np.ndarray
) -> np.ndarray:
    """(6, 6) covariance of (camera centre, rotation in map axes) of a PnP pose (module
    docstring), before any inflation; arguments as ``rvec_tvec_covariance``."""
    cov, _ = rvec_tvec_covariance(X, xy, K, rvec, tvec)
    G = to_map_frame(rvec, tvec)
    out = G @ cov @ G.T
    return 0.5 * (out + out.T)


def inflate(cov: np.ndarray, per_inlier: tuple[float, float], inliers: int) -> np.ndarray:
    """(6, 6) cov of a pose of ``inliers`` inliers with its position block scaled by
    1 + c_position N and its orientation block by 1 + c_orientation N (the cross terms by
    the product of the square roots, so the matrix stays a covariance); per_inlier:
    (c_position, c_orientation) >= 0."""
    fp, fo = (math.sqrt(1.0 + max(0.0, float(c)) * int(inliers)) for c in per_inlier)
    d = np.r_[np.full(3, fp), np.full(3, fo)]
    return np.asarray(cov, np.float64) * np.outer(d, d)


def rotation_error_vector(R_true: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(3,) w in map axes with R_true = exp([w]x) R (both camera-to-map, (3, 3))."""
    return rotation_vector(np.asarray(R_true, np.float64) @ np.asarray(R, np.float64).T)


def mahalanobis2(error: np.ndarray, cov: np.ndarray) -> float:
    """Squared Mahalanobis distance e^T cov^-1 e of an error (k,) under a (k, k) covariance;
    inf when the covariance is singular along the error."""
    e = np.asarray(error, np.float64).reshape(-1)
    try:
        x = np.linalg.solve(np.asarray(cov, np.float64), e)
    except np.linalg.LinAlgError:
        return float("inf")
    return float(e @ x)
