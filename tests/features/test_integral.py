"""Integral image and box sums, checked by hand on a 3x3 array (Bay et al. 2008, eq. 1)."""

from __future__ import annotations

import numpy as np

from app.features.integral import box_sum, integral_image


def test_integral_of_3x3_by_hand():
    img = np.array([[1, 2, 3], [4, 5, 6], [7, 8, 9]], np.uint8)
    expected = np.array([[0, 0, 0, 0], [0, 1, 3, 6], [0, 5, 12, 21], [0, 12, 27, 45]], np.float64)
    np.testing.assert_array_equal(integral_image(img), expected)


def test_box_sums_by_hand():
    img = np.array([[1, 2, 3], [4, 5, 6], [7, 8, 9]], np.uint8)
    s = integral_image(img)
    assert box_sum(s, 0, 0, 3, 3) == 45
    assert box_sum(s, 1, 1, 3, 3) == 5 + 6 + 8 + 9
    assert box_sum(s, 2, 0, 3, 2) == 3 + 6
    assert box_sum(s, 1, 1, 1, 3) == 0


def test_box_sums_match_numpy_on_random_boxes():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (40, 50), dtype=np.uint8)
    s = integral_image(img)
    for _ in range(50):
        x0, x1 = sorted(rng.integers(0, 51, 2))
        y0, y1 = sorted(rng.integers(0, 41, 2))
        assert box_sum(s, x0, y0, x1, y1) == img[y0:y1, x0:x1].sum()
