"""ICP (Besl & McKay 1992) recovers a known rigid motion."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from app.backends.icp import IcpConfig, best_rigid_transform, icp


def _cloud(seed: int, n: int = 300) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 3)) * np.array([3.0, 2.0, 1.0])


def test_closed_form_step_is_exact_on_known_pairs() -> None:
    pts = _cloud(1)
    rot = Rotation.from_euler("xyz", [40, -25, 70], degrees=True).as_matrix()
    t = np.array([1.0, -2.0, 0.5])
    r_est, t_est = best_rigid_transform(pts, pts @ rot.T + t)
    np.testing.assert_allclose(r_est, rot, atol=1e-10)
    np.testing.assert_allclose(t_est, t, atol=1e-10)
    assert np.linalg.det(r_est) == pytest.approx(1.0)


def test_recovers_known_rotation_and_translation() -> None:
    target = _cloud(2)
    rot = Rotation.from_euler("zyx", [12, -8, 5], degrees=True).as_matrix()
    t = np.array([0.3, -0.2, 0.1])
    # source = target moved by the inverse motion, shuffled so order gives nothing away.
    rng = np.random.default_rng(7)
    source = ((target - t) @ rot)[rng.permutation(len(target))]
    result = icp(source, target, IcpConfig(max_iterations=100, tolerance=1e-12))
    np.testing.assert_allclose(result.rotation, rot, atol=1e-6)
    np.testing.assert_allclose(result.translation, t, atol=1e-6)
    assert result.rmse < 1e-6
    assert result.converged


def test_partial_overlap_with_pair_rejection() -> None:
    target = _cloud(3, 400)
    rot = Rotation.from_euler("z", 6, degrees=True).as_matrix()
    t = np.array([0.2, 0.1, 0.0])
    source = (target[:250] - t) @ rot  # the source sees only part of the target
    rng = np.random.default_rng(8)
    source = np.vstack([source, rng.uniform(20, 30, size=(20, 3))])  # plus far outliers
    cfg = IcpConfig(max_iterations=100, tolerance=1e-12, max_pair_distance=1.0)
    result = icp(source, target, cfg)
    np.testing.assert_allclose(result.rotation, rot, atol=1e-4)
    np.testing.assert_allclose(result.translation, t, atol=1e-3)


def test_invalid_input() -> None:
    with pytest.raises(ValueError, match="non-empty"):
        icp(np.zeros((0, 3)), _cloud(0))
    with pytest.raises(ValueError, match="max_iterations"):
        IcpConfig(max_iterations=0)
