"""Salient-point thinning keeps the spacing and covers the cloud."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from app.backends.salient import thin_points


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
