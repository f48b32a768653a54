"""Rotation and scale invariance protocol (reference README) against OpenCV's own scores.

Each of our scores must be at least OpenCV's in ``opencv_figures.json`` minus 0.03. To keep
the suite fast the rotation tests run a subset of the 24 rotations (ROTATIONS below) and
compare the minimum over that subset (a minimum over fewer rotations can only be higher);
``python -m app bench surf --invariance`` runs the full protocol on all four images.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.bench.invariance import (
    RotationScores,
    ScaleScores,
    match_keypoints,
    rotation_scores,
    scale_scores,
)
from app.features import SurfConfig

ROTATIONS = (0, 45, 165, 270)
TOLERANCE = 0.03
CONFIG = SurfConfig(hessian_threshold=100.0)


@functools.cache
def _figures(reference: str) -> dict:
    text = (Path(reference) / "opencv_figures.json").read_text()
    return json.loads(text)["invariance_scores_hessian100"]


@functools.cache
def _gray(reference: str, name: str) -> np.ndarray:
    gray = cv2.imread(f"{reference}/images/{name}", cv2.IMREAD_GRAYSCALE)
    assert gray is not None, f"cannot read reference image {name}"
    return gray


@functools.cache
def _rotation(reference: str, name: str) -> RotationScores:
    return rotation_scores(_gray(reference, name), CONFIG, ROTATIONS)


@functools.cache
def _scale(reference: str, name: str) -> ScaleScores:
    return scale_scores(_gray(reference, name), CONFIG)


@pytest.mark.parametrize("name", ["box.png", "box_in_scene.png"])
def test_descriptor_rotation(surf_reference, name):
    ours = _rotation(str(surf_reference), name).descriptor_inlier_ratio
    theirs = _figures(str(surf_reference))[name]["descriptor_rotation_min_inlier_ratio"]
    assert ours >= theirs - TOLERANCE


@pytest.mark.parametrize("name", ["box.png", "box_in_scene.png"])
def test_detector_rotation_angles(surf_reference, name):
    ours = _rotation(str(surf_reference), name).angle_inlier_ratio
    theirs = _figures(str(surf_reference))[name]["detector_rotation_min_angle_inlier_ratio"]
    assert ours >= theirs - TOLERANCE


@pytest.mark.parametrize("name", ["box.png", "box_in_scene.png"])
def test_detector_rotation_matches(surf_reference, name):
    ours = _rotation(str(surf_reference), name).match_ratio
    theirs = _figures(str(surf_reference))[name]["detector_rotation_min_match_ratio"]
    assert ours >= theirs - TOLERANCE


@pytest.mark.parametrize("name", ["box.png", "aero1_640x480.png"])
def test_descriptor_scale(surf_reference, name):
    ours = _scale(str(surf_reference), name).descriptor_inlier_ratio
    theirs = _figures(str(surf_reference))[name]["descriptor_scale_inlier_ratio_at_1.5_2.0_2.5"]
    assert min(o - (t - TOLERANCE) for o, t in zip(ours, theirs, strict=True)) >= 0


@pytest.mark.parametrize("name", ["box.png", "aero1_640x480.png"])
def test_detector_scale_sizes(surf_reference, name):
    ours = _scale(str(surf_reference), name).size_inlier_ratio
    theirs = _figures(str(surf_reference))[name]["detector_scale_size_inlier_ratio_at_1.5_2.0_2.5"]
    assert min(o - (t - TOLERANCE) for o, t in zip(ours, theirs, strict=True)) >= 0


@pytest.mark.parametrize("name", ["box.png", "aero1_640x480.png"])
def test_detector_scale_matches(surf_reference, name):
    ours = _scale(str(surf_reference), name).match_ratio
    theirs = _figures(str(surf_reference))[name]["detector_scale_match_ratio_at_1.5_2.0_2.5"]
    assert min(o - (t - TOLERANCE) for o, t in zip(ours, theirs, strict=True)) >= 0


def test_protocol_scores_identity_as_perfect():
    """Sanity of the protocol itself: a 0-degree, scale-free comparison of an image with
    itself scores 1 for descriptors (every keypoint matches itself)."""
    rng = np.random.default_rng(3)
    img = cv2.GaussianBlur(rng.integers(0, 256, (160, 160), dtype=np.uint8), (0, 0), 2.0)
    s = scale_scores(img, SurfConfig(hessian_threshold=50.0), scales=(1.0,))
    assert s.match_ratio[0] == 1.0 and s.descriptor_inlier_ratio[0] == 1.0


def test_match_keypoints_lets_detections_serve_several_keypoints():
    """OpenCV's rule: each keypoint takes its best-overlap detection, even one already taken
    by another keypoint; ties go to the lower index, and no overlap gives -1."""
    xy0 = np.array([[10.0, 10.0], [10.5, 10.0], [50.0, 50.0]])
    xy1 = np.array([[10.2, 10.0], [10.2, 10.0], [30.0, 30.0]])
    index, iou = match_keypoints(xy0, np.full(3, 4.0), xy1, np.full(3, 4.0))
    assert index.tolist() == [0, 0, -1]
    assert iou[0] > 0.9 and iou[1] > 0.9 and iou[2] == 0.0
