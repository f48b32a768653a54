"""SURF entry points (`app.features.surf`): split calls equal the combined call, options,
empty and bad inputs."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
from scipy.stats import spearmanr

from app.features import Features, SurfConfig, describe, detect_and_describe


@pytest.fixture(scope="module")
def gray(surf_reference) -> np.ndarray:
    img = cv2.imread(str(surf_reference / "images" / "box.png"), cv2.IMREAD_GRAYSCALE)
    return np.ascontiguousarray(img)


@pytest.fixture(scope="module")
def feats(gray) -> Features:
    return detect_and_describe(gray, SurfConfig(hessian_threshold=400))


def test_result_types_and_conventions(feats):
    n = len(feats)
    assert n > 100
    assert feats.xy.dtype == np.float32 and feats.xy.shape == (n, 2)
    assert feats.descriptors.dtype == np.float32 and feats.descriptors.shape == (n, 64)
    assert feats.laplacian.dtype == np.int8 and set(np.unique(feats.laplacian)) <= {-1, 1}
    assert ((feats.angle >= 0) & (feats.angle < 360)).all()
    np.testing.assert_allclose(np.linalg.norm(feats.descriptors, axis=1), 1.0, atol=1e-5)
    assert (np.diff(feats.response) <= 0).all()  # strongest first
    with pytest.raises(dataclasses.FrozenInstanceError):
        feats.xy = feats.xy  # type: ignore[misc]


def test_describe_at_detected_keypoints_equals_combined(gray, feats):
    config = SurfConfig(hessian_threshold=400)
    again = describe(gray, feats.xy, feats.size, config=config)
    np.testing.assert_allclose(again.angle, feats.angle, atol=1e-3)
    np.testing.assert_allclose(again.descriptors, feats.descriptors, atol=1e-6)
    given = describe(gray, feats.xy, feats.size, feats.angle, config=config)
    np.testing.assert_allclose(given.descriptors, feats.descriptors, atol=1e-6)
    # response, octave and Laplacian are re-measured at the nearest pyramid filter size
    assert (again.laplacian == feats.laplacian).mean() > 0.95
    assert spearmanr(again.response, feats.response)[0] > 0.9
    assert (again.octave == feats.octave).mean() > 0.75


def test_max_keypoints_keeps_the_strongest(gray, feats):
    top = detect_and_describe(gray, SurfConfig(hessian_threshold=400, max_keypoints=50))
    assert len(top) == 50
    np.testing.assert_array_equal(top.xy, feats.xy[:50])
    np.testing.assert_array_equal(top.descriptors, feats.descriptors[:50])


def test_upright_has_angle_270_and_same_keypoints(gray, feats):
    up = detect_and_describe(gray, SurfConfig(hessian_threshold=400, upright=True))
    assert len(up) >= len(feats)
    assert (up.angle == 270.0).all()
    np.testing.assert_array_equal(up.xy[: len(feats)][:10], feats.xy[:10])


def test_extended_sums_refine_the_64d_sums(gray):
    """Each pair of extended bins splits one 64-d sum by a sign (Bay et al. 2008, sec. 4.2)."""
    base = SurfConfig(hessian_threshold=400, max_keypoints=30)
    d64 = detect_and_describe(gray, base).descriptors.reshape(-1, 16, 4)
    ext = detect_and_describe(gray, dataclasses.replace(base, extended=True)).descriptors
    ext = ext.reshape(-1, 16, 8)
    assert ext.shape == (30, 16, 8)
    merged = np.stack(
        [ext[..., 0] + ext[..., 2], ext[..., 4] + ext[..., 6],
         ext[..., 1] + ext[..., 3], ext[..., 5] + ext[..., 7]], axis=-1
    )  # fmt: skip
    merged = merged.reshape(30, -1)
    merged /= np.linalg.norm(merged, axis=1, keepdims=True)
    np.testing.assert_allclose(merged, d64.reshape(30, -1), atol=1e-4)


def test_colour_and_float_inputs_follow_the_dtype_rule(gray, feats):
    bgr = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    config = SurfConfig(hessian_threshold=400)
    np.testing.assert_array_equal(detect_and_describe(bgr, config).xy, feats.xy)
    np.testing.assert_array_equal(detect_and_describe(gray / 255.0, config).xy, feats.xy)


def test_rot90_is_an_exact_symmetry_of_orientation(gray):
    """Rotating by 90 degrees permutes pixels; the keypoint found at the mapped place turns
    by the same angle. OpenCV's angles grow clockwise on screen (y points down), so
    np.rot90, counter-clockwise on screen, subtracts 90 degrees (adds 270)."""
    img = gray[:216, :320]  # multiples of 8 so every octave's grid maps onto itself
    config = SurfConfig(hessian_threshold=400)
    f0 = detect_and_describe(img, config)
    f1 = detect_and_describe(np.ascontiguousarray(np.rot90(img)), config)
    w = img.shape[1]
    mapped = np.column_stack([f0.xy[:, 1], w - 1 - f0.xy[:, 0]])
    d = np.linalg.norm(mapped[:, None, :] - f1.xy[None, :, :], axis=2)
    j = d.argmin(axis=1)
    close = d[np.arange(len(j)), j] < 1.0
    assert close.mean() > 0.7
    turn = (f1.angle[j[close]] - f0.angle[close]) % 360.0
    err = np.minimum(np.abs(turn - 270.0), 360.0 - np.abs(turn - 270.0))
    assert np.median(err) < 2.0


def test_describe_rejects_bad_keypoints(gray):
    with pytest.raises(ValueError, match="shape"):
        describe(gray, np.zeros((3, 2)), np.ones(2))
    with pytest.raises(ValueError, match="outside"):
        describe(gray, np.array([[-5.0, 10.0]]), np.array([20.0]))
    with pytest.raises(ValueError, match="> 0"):
        describe(gray, np.array([[5.0, 10.0]]), np.array([0.0]))
    with pytest.raises(ValueError, match="oriented"):
        describe(gray, np.array([[100.0, 100.0]]), np.array([2000.0]))
    empty = describe(gray, np.zeros((0, 2)), np.zeros(0))
    assert empty.xy.shape == (0, 2) and empty.descriptors.shape == (0, 64)


def test_config_must_be_a_surfconfig(gray):
    with pytest.raises(ValueError, match="SurfConfig"):
        detect_and_describe(gray, {"hessian_threshold": 100})  # type: ignore[arg-type]


def test_concurrent_calls_give_the_serial_results(gray):
    """The API runs extractions from a thread pool; results must not depend on it."""
    from concurrent.futures import ThreadPoolExecutor

    crops = [np.ascontiguousarray(gray[i * 20 : i * 20 + 160, :]) for i in range(4)]
    serial = [detect_and_describe(c) for c in crops]
    with ThreadPoolExecutor(max_workers=4) as pool:
        parallel = list(pool.map(detect_and_describe, crops))
    for a, b in zip(serial, parallel, strict=True):
        np.testing.assert_array_equal(a.xy, b.xy)
        np.testing.assert_array_equal(a.descriptors, b.descriptors)
