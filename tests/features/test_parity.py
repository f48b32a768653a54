"""Parity with OpenCV 4.10's SURF on its own outputs in tests/data/surf-reference.

Thresholds are those of issue 2: counts within 10%; 90% of OpenCV's keypoints have one of
ours within 1.5 px and 20% in size, 85% the other way round; of those pairs 90% agree in
angle within 10 degrees, median descriptor distance <= 0.2, response Spearman >= 0.9;
graf1 -> graf3 correct matches at least 90% of OpenCV's.
"""

from __future__ import annotations

import functools
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.stats import spearmanr

from app.features import Features, SurfConfig, detect_and_describe

IMAGES = (
    "graf1_640x480", "leuvenA_640x480", "aero1_640x480", "basketball1_640x480",
    "box", "box_in_scene", "graf1", "graf3",
)  # fmt: skip


@functools.cache
def _ours(gray_bytes: bytes, shape: tuple[int, int], threshold: float) -> Features:
    gray = np.frombuffer(gray_bytes, np.uint8).reshape(shape)
    return detect_and_describe(gray, SurfConfig(hessian_threshold=threshold))


def _load(reference: Path, threshold: int, name: str) -> tuple[dict, Features]:
    ref = dict(np.load(reference / f"opencv_h{threshold}" / f"{name}.surf.npz"))
    ref["desc"] = ref["desc"].astype(np.float32)  # stored as float16 (tests/data README)
    gray = cv2.imread(str(reference / "images" / f"{name}.png"), cv2.IMREAD_GRAYSCALE)
    assert gray is not None, f"cannot read reference image {name}.png"
    return ref, _ours(gray.tobytes(), gray.shape, float(threshold))


def _pairs(xy_a, size_a, xy_b, size_b):
    """For each keypoint of a: index of the nearest of b and whether it is within 1.5 px
    and 20% in size."""
    dist, idx = cKDTree(xy_b).query(xy_a)
    ok = (dist <= 1.5) & (np.abs(size_b[idx] - size_a) <= 0.2 * size_a)
    return idx, ok


@pytest.mark.parametrize("threshold", [100, 400])
@pytest.mark.parametrize("name", IMAGES)
def test_keypoints_and_descriptors_match_opencv(surf_reference, name, threshold):
    ref, ours = _load(surf_reference, threshold, name)
    n_ref = len(ref["x"])
    assert abs(len(ours) - n_ref) <= 0.1 * n_ref

    ref_xy = np.column_stack([ref["x"], ref["y"]])
    idx, ok = _pairs(ref_xy, ref["size"], ours.xy, ours.size)
    _, back = _pairs(ours.xy, ours.size, ref_xy, ref["size"])
    assert ok.mean() >= 0.90
    assert back.mean() >= 0.85

    d_angle = np.abs(ours.angle[idx[ok]] - ref["angle"][ok]) % 360.0
    d_angle = np.minimum(d_angle, 360.0 - d_angle)
    assert (d_angle <= 10.0).mean() >= 0.90
    d_desc = np.linalg.norm(ours.descriptors[idx[ok]] - ref["desc"][ok], axis=1)
    assert np.median(d_desc) <= 0.2
    assert spearmanr(ours.response[idx[ok]], ref["response"][ok])[0] >= 0.9
    assert (ours.laplacian[idx[ok]] == ref["class_id"][ok]).mean() >= 0.9
    assert (ours.octave[idx[ok]] == ref["octave"][ok]).mean() >= 0.9


def _correct_matches(d1, xy1, d2, xy2, hom) -> int:
    """Matches passing Lowe's ratio test (0.7) that land within 3 px of the true position."""
    pairs = cv2.BFMatcher(cv2.NORM_L2).knnMatch(d1, d2, k=2)
    good = [m for m, n in (p for p in pairs if len(p) == 2) if m.distance < 0.7 * n.distance]
    q = np.array([m.queryIdx for m in good])
    t = np.array([m.trainIdx for m in good])
    projected = cv2.perspectiveTransform(xy1[q].reshape(-1, 1, 2).astype(np.float64), hom)
    return int((np.linalg.norm(projected.reshape(-1, 2) - xy2[t], axis=1) <= 3.0).sum())


@pytest.mark.parametrize("threshold", [400])
def test_graf1_to_graf3_correct_matches(surf_reference, threshold):
    fs = cv2.FileStorage(str(surf_reference / "images" / "graf1_to_graf3_H.xml"), 0)
    node = fs.getFirstTopLevelNode()
    hom = node.mat()
    fs.release()
    assert hom is not None and hom.shape == (3, 3)
    ref1, ours1 = _load(surf_reference, threshold, "graf1")
    ref3, ours3 = _load(surf_reference, threshold, "graf3")
    theirs = _correct_matches(
        ref1["desc"], np.column_stack([ref1["x"], ref1["y"]]),
        ref3["desc"], np.column_stack([ref3["x"], ref3["y"]]), hom,
    )  # fmt: skip
    ours = _correct_matches(ours1.descriptors, ours1.xy, ours3.descriptors, ours3.xy, hom)
    assert theirs > 100
    assert ours >= 0.9 * theirs
