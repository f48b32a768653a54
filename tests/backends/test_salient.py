"""Salient-point thinning keeps the spacing and covers the cloud."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from app.backends.salient import algorithm1, thin_points


@pytest.mark.parametrize("spacing", [0.3, 0.6, 1.5])
def test_kept_points_respect_spacing_and_cover_the_cloud(spacing: float) -> None:
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 6, size=(5000, 3))
    kept = thin_points(pts, spacing)
    assert kept.dtype == np.int64 and np.all(np.diff(kept) > 0)
    k = pts[kept]
    d, _ = cKDTree(k).query(k, k=2)
    assert d[:, 1].min() >= spacing
    # maximality: every dropped point has a kept point within the spacing.
    d_all, _ = cKDTree(k).query(pts, k=1)
    assert d_all.max() < spacing


def test_hand_checked_line() -> None:
    pts = np.array([[0, 0, 0], [0.5, 0, 0], [1.0, 0, 0], [1.2, 0, 0], [3, 0, 0]], float)
    np.testing.assert_array_equal(thin_points(pts, 0.6), [0, 2, 4])


def test_priority_decides_who_stays() -> None:
    pts = np.array([[0, 0, 0], [0.1, 0, 0], [5, 5, 5]], float)
    np.testing.assert_array_equal(thin_points(pts, 0.6), [0, 2])
    np.testing.assert_array_equal(thin_points(pts, 0.6, priority=np.array([1, 9, 0])), [1, 2])


def test_empty_and_invalid() -> None:
    assert thin_points(np.zeros((0, 3))).shape == (0,)
    with pytest.raises(ValueError, match="spacing"):
        thin_points(np.zeros((2, 3)), 0.0)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        thin_points(np.zeros((2, 2)))


def test_algorithm1_hand_checked() -> None:
    # norms 1.0, 1.3, 2.0, 2.5, 0.3 in database order: 1.3 is within 0.6 of 1.0, 2.5 of 2.0.
    pts = np.array([[1.0, 0, 0], [0, 1.3, 0], [0, 0, 2.0], [2.5, 0, 0], [0, 0.3, 0]])
    np.testing.assert_array_equal(algorithm1(pts, 0.6), [0, 2, 4])
    # the order of the visit decides who stays
    np.testing.assert_array_equal(algorithm1(pts, 0.6, order=np.array([3, 0, 1, 2, 4])), [0, 3, 4])


def test_algorithm1_compares_norms_not_positions() -> None:
    """Far-apart points on one sphere around the origin count as the same: the whole cloud
    keeps about one point per threshold of norm range."""
    rng = np.random.default_rng(1)
    pts = rng.uniform(-20, 20, size=(3000, 3))
    kept = algorithm1(pts, 0.6)
    norms = np.linalg.norm(pts, axis=1)
    kn = np.sort(norms[kept])
    assert np.diff(kn).min() >= 0.6
    assert len(kept) <= (norms.max() - norms.min()) / 0.6 + 1
    # maximal in its visit order: every dropped point is within 0.6 of a kept norm
    dropped = np.setdiff1d(np.arange(len(pts)), kept)
    assert np.abs(norms[dropped, None] - norms[None, kept]).min(axis=1).max() < 0.6
    # while in space the kept points are metres apart and most of the cloud is uncovered
    assert cKDTree(pts[kept]).query(pts, k=1)[0].max() > 5.0


def test_algorithm1_invalid() -> None:
    with pytest.raises(ValueError, match="threshold"):
        algorithm1(np.zeros((2, 3)), 0.0)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        algorithm1(np.zeros((2, 2)))
    assert algorithm1(np.zeros((0, 3))).shape == (0,)
