"""XFeat through OpenCV's DNN module: the post-processing on known arrays, then the network on
real photos (the SURF reference images), whose features must follow the image."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from app.features.xfeat import (
    CELL,
    detect_and_describe_xfeat,
    keypoint_probability,
    local_maxima,
    map_coordinates,
    network_input,
    sample_bicubic,
    sample_bilinear,
)
from app.localize.verify import mutual_matches


def test_keypoint_probability_unfolds_each_cell_into_its_pixels() -> None:
    logits = np.zeros((65, 2, 3), np.float32)
    logits[64] = 10.0  # every cell: most likely no keypoint
    logits[3 * 8 + 5, 1, 2] = 20.0  # cell (row 1, col 2): its pixel (row 3, col 5)
    prob = keypoint_probability(logits)
    assert prob.shape == (16, 24)
    y, x = np.unravel_index(np.argmax(prob), prob.shape)
    assert (y, x) == (1 * CELL + 3, 2 * CELL + 5)
    assert prob[y, x] == pytest.approx(1.0, abs=1e-4)
    # the "no keypoint" share is dropped: a cell's 64 pixels sum to less than one
    cells = prob.reshape(2, 8, 3, 8).sum(axis=(1, 3))
    assert np.all(cells <= 1.0 + 1e-6) and cells[0, 0] < 0.01


def test_local_maxima_keep_one_peak_per_window_above_the_threshold() -> None:
    prob = np.zeros((40, 40), np.float32)
    prob[10, 10], prob[11, 12] = 0.5, 0.4  # within one 5x5 window: only the higher stays
    prob[30, 20] = 0.3
    prob[20, 30] = 0.04  # below the threshold
    prob[39, 5] = 0.9  # on the last row, which the descriptor sampling cannot read
    xy = local_maxima(prob)
    assert sorted(map(tuple, xy.tolist())) == [(10, 10), (20, 30)]


def test_samplers_reproduce_smooth_maps() -> None:
    yy, xx = np.mgrid[0:12, 0:20].astype(np.float32)
    plane = np.stack([2 * xx + 3 * yy + 1, xx - yy])  # (2, 12, 20)
    rng = np.random.default_rng(0)
    uv = np.stack([rng.uniform(1, 17, 50), rng.uniform(1, 9, 50)], axis=1)
    expected = np.stack([2 * uv[:, 0] + 3 * uv[:, 1] + 1, uv[:, 0] - uv[:, 1]], axis=1)
    np.testing.assert_allclose(sample_bilinear(plane, uv), expected, atol=1e-4)
    # at the map's own nodes the cubic gives the node values
    nodes = np.array([[1.0, 1.0], [7.0, 4.0], [18.0, 10.0]])
    np.testing.assert_allclose(sample_bicubic(plane, nodes)[:, 0], [6.0, 27.0, 67.0], atol=1e-4)


def test_bicubic_sampling_agrees_with_opencv() -> None:
    """Keys' cubic convolution with a = -0.75 and zero outside the map is OpenCV's INTER_CUBIC
    with a constant 0 border: two independent implementations of one definition."""
    rng = np.random.default_rng(4)
    m = rng.normal(size=(3, 11, 17)).astype(np.float32)
    uv = np.stack([rng.uniform(-1.5, 17.5, 200), rng.uniform(-1.5, 11.5, 200)], axis=1)
    mx = np.ascontiguousarray(uv[:, :1], np.float32)
    my = np.ascontiguousarray(uv[:, 1:], np.float32)
    hwc = np.ascontiguousarray(m.transpose(1, 2, 0))
    ref = cv2.remap(hwc, mx, my, cv2.INTER_CUBIC, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    np.testing.assert_allclose(sample_bicubic(m, uv), ref.reshape(200, 3), atol=2e-3)


def test_pixels_address_the_eighth_maps_as_the_network_reads_them() -> None:
    uv = map_coordinates(np.array([[0, 0], [639, 351]]), 640, 352, 80, 44)
    np.testing.assert_allclose(uv, [[-0.5, -0.5], [79.5, 43.5]])


def test_network_input_is_a_multiple_of_32() -> None:
    x, (sx, sy) = network_input(np.full((360, 650), 128, np.uint8))
    assert x.shape == (1, 1, 352, 640) and x.dtype == np.float32
    assert float(x.max()) == pytest.approx(128 / 255)
    assert (sx, sy) == pytest.approx((650 / 640, 360 / 352))


@pytest.fixture(scope="module")
def graf(surf_reference: Path) -> np.ndarray:
    return cv2.imread(str(surf_reference / "images" / "graf1.png"), cv2.IMREAD_GRAYSCALE)


def test_features_of_a_real_photo(graf: np.ndarray) -> None:
    f = detect_and_describe_xfeat(graf, 500)
    h, w = graf.shape
    assert 300 <= len(f) <= 500
    assert f.dim == 64
    np.testing.assert_allclose(np.linalg.norm(f.descriptors, axis=1), 1.0, atol=1e-5)
    assert np.all(f.xy >= -0.5) and np.all(f.xy[:, 0] < w) and np.all(f.xy[:, 1] < h)
    assert np.all(np.diff(f.response) <= 0) and f.response[-1] > 0  # strongest first
    # no scale or orientation of its own: one cell's size, angle 0
    cell = CELL * (w / (w // 32 * 32) + h / (h // 32 * 32)) / 2
    assert np.ptp(f.size) == 0 and f.size[0] == pytest.approx(cell)
    assert not f.angle.any()
    fewer = detect_and_describe_xfeat(graf, 100)
    np.testing.assert_array_equal(fewer.xy, f.xy[:100])


def test_matches_follow_a_known_homography(graf: np.ndarray) -> None:
    """A rotated, shrunk and shifted copy, darker and noisier: the mutual matches land where
    the homography sends their keypoints."""
    h, w = graf.shape
    homography = np.array([[0.85, -0.12, 40.0], [0.10, 0.88, 20.0], [0.0, 0.0, 1.0]])
    warped = cv2.warpPerspective(graf, homography, (w, h), flags=cv2.INTER_LINEAR)
    rng = np.random.default_rng(1)
    dark = np.clip(warped.astype(np.float32) * 0.45 + rng.normal(0, 3, warped.shape), 0, 255)
    a = detect_and_describe_xfeat(graf, 1000)
    b = detect_and_describe_xfeat(dark.astype(np.uint8), 1000)
    qi, ri = mutual_matches(a.descriptors, b.descriptors, 0.9)
    assert len(qi) >= 150
    projected = cv2.perspectiveTransform(a.xy[qi].reshape(-1, 1, 2).astype(np.float64),
                                         homography).reshape(-1, 2)  # fmt: skip
    error = np.linalg.norm(projected - b.xy[ri], axis=1)
    assert np.median(error) < 2.5 and np.mean(error < 6.0) >= 0.8
    # the same descriptors against an unrelated photo find far fewer mutual matches
    other = detect_and_describe_xfeat(cv2.rotate(graf, cv2.ROTATE_180), 1000)
    assert len(mutual_matches(a.descriptors, other.descriptors, 0.9)[0]) < len(qi) / 3


def test_mutual_matches_on_known_descriptors() -> None:
    rng = np.random.default_rng(2)
    ref = rng.normal(size=(200, 64)).astype(np.float32)
    ref /= np.linalg.norm(ref, axis=1, keepdims=True)
    perm = rng.permutation(200)
    query = ref[perm] + rng.normal(0, 0.02, (200, 64)).astype(np.float32)
    query /= np.linalg.norm(query, axis=1, keepdims=True)
    qi, ri = mutual_matches(query, ref, 0.9)
    assert len(qi) == 200 and np.array_equal(ri, perm[qi])
    # a reference holding two copies of each descriptor leaves nothing distinct to match
    twice = np.concatenate([ref, ref])
    assert len(mutual_matches(query, twice, 0.9)[0]) == 0
    assert len(mutual_matches(query[:0], ref, 0.9)[0]) == 0
