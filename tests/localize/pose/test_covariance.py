"""The pose covariance: its Jacobians, and a Monte Carlo check that it matches the spread of
PnP poses under injected pixel noise."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
import pytest
from scipy.stats import chi2

from app.localize.pose.covariance import (
    inflate,
    left_jacobian,
    mahalanobis2,
    pose_covariance,
    rotation_error_vector,
    rvec_tvec_covariance,
    to_map_frame,
)
from app.localize.pose.pnp import camera_pose, solve_pnp
from app.maps.cameras import project


def _world_to_camera(R: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    rvec, _ = cv2.Rodrigues(R.T)
    return rvec.reshape(3, 1), (-R.T @ C).reshape(3, 1)


def test_left_jacobian_is_the_derivative_of_the_exponential() -> None:
    rng = np.random.default_rng(0)
    for phi in (rng.normal(size=3), np.array([1e-10, 0.0, 0.0]), np.array([0.0, 3.0, 0.1])):
        R, _ = cv2.Rodrigues(phi)
        d = 1e-6 * rng.normal(size=3)
        Rd, _ = cv2.Rodrigues(phi + d)
        np.testing.assert_allclose(
            rotation_error_vector(Rd, R), left_jacobian(phi) @ d, rtol=1e-4, atol=1e-12
        )


def test_the_map_frame_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(1)
    r, t = rng.normal(size=3), rng.normal(size=3) * 3.0

    def centre_and_rotation(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        R, C = camera_pose(p[:3], p[3:])
        return C, R

    C0, R0 = centre_and_rotation(np.r_[r, t])
    numeric = np.zeros((6, 6))
    h = 1e-6
    for i in range(6):
        step = np.zeros(6)
        step[i] = h
        (Cp, Rp), (Cm, Rm) = (
            centre_and_rotation(np.r_[r, t] + step),
            centre_and_rotation(np.r_[r, t] - step),
        )
        numeric[:3, i] = (Cp - Cm) / (2 * h)
        numeric[3:, i] = (rotation_error_vector(Rp, R0) - rotation_error_vector(Rm, R0)) / (2 * h)
    np.testing.assert_allclose(to_map_frame(r, t), numeric, atol=1e-6)


def test_the_covariance_matches_the_spread_of_poses_under_pixel_noise(
    views: Any, camera_at: Any
) -> None:
    """500 PnP solutions of one camera from 150 points under 0.7 px Gaussian noise: the
    propagated covariance of (centre, rotation in map axes) matches their spread."""
    rng = np.random.default_rng(2)
    cam = camera_at([0.7, 1.5, 1.2], [0.5, 10.0, 1.5])
    uv, z = project(cam, views.points)
    w, h = views.size
    vis = np.flatnonzero((z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0)
                         & (uv[:, 1] < h))  # fmt: skip
    pick = rng.choice(vis, 150, replace=False)
    X, x_true = views.points[pick], uv[pick]
    sigma = 0.7
    errors, covs = [], []
    for _ in range(500):
        x = x_true + rng.normal(0.0, sigma, x_true.shape)
        solved = solve_pnp(X, x, views.K, 6.0, 200, 0.9999, 10.0)
        assert solved is not None
        rvec, tvec, mask = solved
        assert mask.all()
        R, C = camera_pose(rvec, tvec)
        errors.append(np.r_[C - cam.C, rotation_error_vector(R, cam.R)])  # R = exp([w]x) R_true
        covs.append(pose_covariance(X, x, views.K, rvec, tvec))
    E = np.array(errors)
    spread = np.cov(E.T)
    predicted = np.mean(covs, axis=0)
    # every standard deviation within 12 % (500 samples: ~3 % sampling error), the
    # correlations within 0.12 (sampling error ~0.045; the strong ones, 0.99, much closer)
    np.testing.assert_allclose(np.sqrt(np.diag(spread)), np.sqrt(np.diag(predicted)), rtol=0.12)

    def correlation(c: np.ndarray) -> np.ndarray:
        sd = np.sqrt(np.diag(c))
        return c / np.outer(sd, sd)

    np.testing.assert_allclose(correlation(spread), correlation(predicted), atol=0.12)
    # each solution's own covariance covers the truth as often as it says
    d2p = np.array([mahalanobis2(e[:3], c[:3, :3]) for e, c in zip(E, covs, strict=True)])
    d2o = np.array([mahalanobis2(e[3:], c[3:, 3:]) for e, c in zip(E, covs, strict=True)])
    limit = chi2.ppf(0.95, 3)
    assert 0.92 <= np.mean(d2p <= limit) <= 0.98
    assert 0.92 <= np.mean(d2o <= limit) <= 0.98
    # a centimetre-level camera, so the test is about something
    assert 1e-3 < np.sqrt(np.trace(spread[:3, :3])) < 0.05


def test_sigma_is_the_unbiased_residual_estimate(views: Any, camera_at: Any) -> None:
    rng = np.random.default_rng(3)
    cam = camera_at([0.0, 0.0, 1.0], [0.0, 10.0, 1.0])
    uv, z = project(cam, views.points)
    keep = np.flatnonzero((z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < 1536) & (uv[:, 1] >= 0)
                          & (uv[:, 1] < 1024))[:400]  # fmt: skip
    x = uv[keep] + rng.normal(0, 0.5, (len(keep), 2))
    rvec, tvec = _world_to_camera(cam.R, cam.C)
    rvec, tvec = cv2.solvePnPRefineLM(views.points[keep], x, views.K, None, rvec, tvec)
    _, s = rvec_tvec_covariance(views.points[keep], x, views.K, rvec, tvec)
    assert s == pytest.approx(0.5, rel=0.06)
    with pytest.raises(ValueError, match="at least 4"):
        rvec_tvec_covariance(views.points[:3], x[:3], views.K, rvec, tvec)


def test_inflation_and_mahalanobis() -> None:
    cov = np.diag([1.0, 1.0, 1.0, 4.0, 4.0, 4.0])
    cov[0, 3] = cov[3, 0] = 0.5
    out = inflate(cov, (0.01, 0.03), 100)  # variances x2 and x4, cross terms x sqrt(8)
    np.testing.assert_allclose(np.diag(out), [2, 2, 2, 16, 16, 16])
    assert out[0, 3] == pytest.approx(0.5 * np.sqrt(8.0))
    np.testing.assert_array_equal(inflate(cov, (0.0, 0.0), 500), cov)
    assert np.all(np.linalg.eigvalsh(out) > 0)
    assert mahalanobis2(np.array([2.0, 0, 0]), np.diag([4.0, 1, 1])) == pytest.approx(1.0)
    assert mahalanobis2(np.array([1.0, 0, 0]), np.zeros((3, 3))) == float("inf")
