"""Fast-Hessian detector: box patterns, a synthetic blob, layer layout."""

from __future__ import annotations

import cv2
import numpy as np

from app.features import SurfConfig, detect_and_describe
from app.features.hessian import DXX, DXY, layer_sizes, scale_pattern


def _blob(sigma: float, side: int, centre: tuple[float, float], bright: bool = True):
    yy, xx = np.mgrid[0:side, 0:side]
    g = np.exp(-((xx - centre[0]) ** 2 + (yy - centre[1]) ** 2) / (2 * sigma**2))
    return (40 + 180 * g).astype(np.uint8) if bright else (220 - 180 * g).astype(np.uint8)


def test_patterns_scale_to_means_of_equal_lobes():
    boxes, w = scale_pattern(DXX, 9, 15)
    np.testing.assert_array_equal(boxes, [[0, 3, 5, 12], [5, 3, 10, 12], [10, 3, 15, 12]])
    np.testing.assert_allclose(w, [1 / 45, -2 / 45, 1 / 45], rtol=1e-6)
    boxes, w = scale_pattern(DXY, 9, 9)
    np.testing.assert_array_equal(boxes[0], [1, 1, 4, 4])
    np.testing.assert_allclose(w, [1 / 9, -1 / 9, -1 / 9, 1 / 9], rtol=1e-6)


def test_layer_sizes_follow_opencv():
    sizes = layer_sizes(SurfConfig(n_octaves=2, n_octave_layers=3))
    assert sizes == [
        (0, 9, 1), (0, 15, 1), (0, 21, 1), (0, 27, 1), (0, 33, 1),
        (1, 18, 2), (1, 30, 2), (1, 42, 2), (1, 54, 2), (1, 66, 2),
    ]  # fmt: skip


def test_bright_blob_gives_one_keypoint_at_its_centre():
    """A Gaussian blob of std sigma peaks at sampling scale s ~ sigma, i.e. size ~ 7.5 sigma
    (s = 1.2 size / 9); the box approximation puts it somewhat lower, so allow 30%."""
    centre = (63.3, 60.6)
    f = detect_and_describe(_blob(3.2, 128, centre), SurfConfig(hessian_threshold=100))
    assert len(f) == 1
    np.testing.assert_allclose(f.xy[0], centre, atol=0.5)
    assert abs(f.size[0] - 7.5 * 3.2) <= 0.3 * 7.5 * 3.2
    assert f.laplacian[0] == -1  # bright blob: negative trace
    dark = detect_and_describe(_blob(3.2, 128, centre, bright=False))
    assert len(dark) == 1 and dark.laplacian[0] == 1


def test_blob_size_grows_with_its_scale():
    small = detect_and_describe(_blob(3.0, 200, (100.0, 100.0)))
    large = detect_and_describe(_blob(6.0, 200, (100.0, 100.0)))
    assert len(small) >= 1 and len(large) >= 1
    assert 1.7 <= large.size[0] / small.size[0] <= 2.3


def test_flat_and_tiny_images_give_no_features():
    for img in (
        np.full((100, 120), 77, np.uint8),
        np.zeros((1, 1), np.uint8),
        np.random.default_rng(0).integers(0, 256, (8, 9), dtype=np.uint8),
    ):
        f = detect_and_describe(img)
        assert len(f) == 0
        assert f.xy.shape == (0, 2) and f.descriptors.shape == (0, 64)
        assert f.laplacian.dtype == np.int8 and f.octave.dtype == np.int32


def test_symmetric_cross_gives_a_centre_and_four_equal_arms():
    """OpenCV's SURF regression case: a 100x100 white image with a dark 3 px cross from 30 to
    69 gives 5 keypoints (hessian 8000, 3 octaves, 4 layers, extended), one exactly at
    (50, 50) and four of equal response."""
    cross = np.full((100, 100), 255, np.uint8)
    cv2.line(cross, (30, 50), (69, 50), 100, 3)
    cv2.line(cross, (50, 30), (50, 69), 100, 3)
    config = SurfConfig(hessian_threshold=8000.0, n_octaves=3, n_octave_layers=4, extended=True)
    f = detect_and_describe(cross, config)
    assert len(f) == 5
    centre = (f.xy == 50.0).all(axis=1)
    assert centre.sum() == 1
    arms = f.response[~centre]
    np.testing.assert_allclose(arms, arms[0], rtol=1e-6)
