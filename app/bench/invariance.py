"""Rotation and scale invariance protocol of OpenCV's feature tests, on our SURF.

Two keypoints correspond when their circles (radius size / 2) overlap with an
intersection-over-union of at least 0.5. Detector rotation: detect with a 16 px border of
the image masked out, rotate image and mask onto a canvas of the diagonal's size, detect in
the rotated image under the rotated mask, map the original keypoints, and score the fraction
of originals whose best-overlapping detection corresponds (match ratio) and, among those,
the fraction whose angle differs by less than 15 degrees. Descriptor rotation: descriptors at
the mapped keypoints of the rotated image, brute-force L2 matched from the original, counted
when they land on a corresponding keypoint. Scale: downscale by 1.5, 2.0 and 2.5 with
``cv2.resize`` (INTER_LINEAR_EXACT), map the detections of the small image up by
x * s + (s - 1) / 2 and sizes by s, and score them against the full-size detections the
same way (match ratio over the small image's keypoints; size inliers: sizes within 0.8x).

As in OpenCV's ``matchKeyPoints``, each keypoint takes the detection of highest overlap
among all of the other set: a detection may serve several keypoints (there is no one-to-one
assignment), which is what the reference figures in ``opencv_figures.json`` count.
Bay et al. 2008, sec. 5 evaluate repeatability the same way (Mikolajczyk et al. 2005).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from app.features._jit import jit
from app.features.config import SurfConfig
from app.features.surf import describe, detect_and_describe
from app.features.types import Features

ROTATIONS = tuple(range(0, 360, 15))
SCALES = (1.5, 2.0, 2.5)
MIN_IOU = 0.5
BORDER = 16
# Scale mapping x * s + OFFSET * (s - 1) / 2 aligns pixel centres of the two resolutions. The
# reference figures use it; OpenCV's upstream test maps by x * s alone (OFFSET = 0), which
# moves the reference images' scale figures by at most 0.007.
OFFSET = 1.0


@jit()
def circle_iou(x0, y0, r0, x1, y1, r1):  # pragma: no cover
    """Intersection over union of two discs (OpenCV's calcIntersectRatio)."""
    c = np.sqrt((x0 - x1) ** 2 + (y0 - y1) ** 2)
    if r0 + r1 <= c:
        return 0.0
    small, big = min(r0, r1), max(r0, r1)
    if c + small <= big:
        inter = np.pi * small * small
    else:
        a0 = 2.0 * np.arccos(min(max((r0 * r0 + c * c - r1 * r1) / (2.0 * r0 * c), -1.0), 1.0))
        a1 = 2.0 * np.arccos(min(max((r1 * r1 + c * c - r0 * r0) / (2.0 * r1 * c), -1.0), 1.0))
        inter = 0.5 * r0 * r0 * (a0 - np.sin(a0)) + 0.5 * r1 * r1 * (a1 - np.sin(a1))
    return inter / (np.pi * (r0 * r0 + r1 * r1) - inter)


@jit()
def match_keypoints(xy0, r0, xy1, r1):  # pragma: no cover
    """Best-IoU partner in set 1 of each keypoint of set 0 (OpenCV's ``matchKeyPoints``).

    xy0 (N0, 2) already mapped into set 1's frame, r0 (N0,), xy1 (N1, 2), r1 (N1,).
    Every keypoint of set 0 searches all of set 1, so one keypoint of set 1 may be the
    partner of several; on equal overlap the lower index wins. Returns index (N0,) int64
    (-1: no overlap at all) and iou (N0,) float64.
    """
    order = np.argsort(xy1[:, 0])
    xs = xy1[order, 0]
    reach = r1.max() if r1.size else 0.0
    index = np.full(xy0.shape[0], -1, np.int64)
    best_iou = np.zeros(xy0.shape[0])
    for i in range(xy0.shape[0]):
        # discs overlap only when |dx| < r0 + r1, so a window on x bounds the search
        lo = np.searchsorted(xs, xy0[i, 0] - r0[i] - reach)
        hi = np.searchsorted(xs, xy0[i, 0] + r0[i] + reach, side="right")
        best, best_k = 0.0, -1
        for k in np.sort(order[lo:hi]):
            v = circle_iou(xy0[i, 0], xy0[i, 1], r0[i], xy1[k, 0], xy1[k, 1], r1[k])
            if v > best:
                best, best_k = v, k
        index[i], best_iou[i] = best_k, best
    return index, best_iou


def border_mask(shape: tuple[int, ...]) -> np.ndarray:
    """(H, W) uint8 mask, 255 except for a BORDER-pixel frame."""
    mask = np.zeros(shape[:2], np.uint8)
    mask[BORDER:-BORDER, BORDER:-BORDER] = 255
    return mask


def rotate_image(gray: np.ndarray, angle: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Image rotated by ``angle`` degrees onto a diagonal-sized canvas, its rotated border
    mask, and the 3x3 float64 homography from original to canvas pixel coordinates."""
    h, w = gray.shape
    diag = float(np.sqrt(np.float32(w * w + h * h)))
    t = np.deg2rad(angle)
    rot = np.array([[np.cos(t), -np.sin(t), 0], [np.sin(t), np.cos(t), 0], [0, 0, 1]])
    to_origin = np.array([[1, 0, -(w // 2)], [0, 1, -(h // 2)], [0, 0, 1]], dtype=np.float64)
    to_canvas = np.array([[1, 0, diag / 2], [0, 1, diag / 2], [0, 0, 1]])
    hom = to_canvas @ rot @ to_origin
    side = int(round(diag))
    out = cv2.warpPerspective(gray, hom, (side, side))
    mask = cv2.warpPerspective(border_mask(gray.shape), hom, (side, side))
    return out, mask, hom


def _apply(hom: np.ndarray, xy: np.ndarray) -> np.ndarray:
    return cv2.perspectiveTransform(xy.reshape(-1, 1, 2).astype(np.float64), hom).reshape(-1, 2)


def _in_mask(mask: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(N,) bool: the detection mask, applied at the keypoint's rounded position.

    OpenCV's SURF applies a mask inside the detector instead: a grid maximum is kept when at
    least half of its filter box lies on non-zero mask pixels. For keypoints away from the
    mask's edge both rules agree; on the reference images, recovering each keypoint's grid
    box and applying OpenCV's rule moved no figure by more than 0.001, so the simpler rule
    stands here.
    """
    col = np.clip(np.rint(xy[:, 0]).astype(int), 0, mask.shape[1] - 1)
    row = np.clip(np.rint(xy[:, 1]).astype(int), 0, mask.shape[0] - 1)
    return mask[row, col] > 0


def _nearest_descriptor(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Index in b of the L2-nearest descriptor of each row of a (brute force)."""
    d2 = (a * a).sum(1)[:, None] - 2.0 * a @ b.T + (b * b).sum(1)[None, :]
    return np.argmin(d2, axis=1)


def _desc_inliers(target: Features, nearest: np.ndarray) -> int:
    """Matches i -> nearest[i] that land on a keypoint overlapping keypoint i (IoU >= 0.5)."""
    count = 0
    for i, j in enumerate(nearest):
        xi, yi = target.xy[i]
        xj, yj = target.xy[j]
        iou = circle_iou(xi, yi, target.size[i] / 2.0, xj, yj, target.size[j] / 2.0)
        count += iou >= MIN_IOU
    return count


@dataclass(frozen=True)
class RotationScores:
    """Minimum over the rotations tried of each ratio (OpenCV's figures are such minima)."""

    match_ratio: float
    angle_inlier_ratio: float
    descriptor_inlier_ratio: float


def rotation_scores(
    gray: np.ndarray, config: SurfConfig, angles: tuple[int, ...] = ROTATIONS
) -> RotationScores:
    """Detector and descriptor rotation invariance of our SURF on one image."""
    f0 = detect_and_describe(gray, config)
    f0 = f0.take(_in_mask(border_mask(gray.shape), f0.xy))
    match, angle_ok, desc = [], [], []
    for angle in angles:
        img1, mask1, hom = rotate_image(gray, angle)
        f1 = detect_and_describe(img1, config)
        f1 = f1.take(_in_mask(mask1, f1.xy))
        xy0 = _apply(hom, f0.xy)
        idx, iou = match_keypoints(xy0, f0.size / 2.0, f1.xy.astype(np.float64), f1.size / 2.0)
        hit = iou >= MIN_IOU
        match.append(hit.sum() / len(f0))
        diff = np.abs((f0.angle[hit] + angle) % 360.0 - f1.angle[idx[hit]])
        diff = np.minimum(diff, 360.0 - diff)
        if hit.any():  # OpenCV scores angles only at rotations with some match
            angle_ok.append(float((diff < 15.0).mean()))
        mapped = describe(img1, xy0.astype(np.float32), f0.size, config=config)
        nearest = _nearest_descriptor(f0.descriptors, mapped.descriptors)
        desc.append(_desc_inliers(mapped, nearest) / len(f0))
    return RotationScores(float(min(match)), float(min(angle_ok, default=0.0)), float(min(desc)))


@dataclass(frozen=True)
class ScaleScores:
    """Per scale (1.5, 2.0, 2.5 by default): detector match, size inlier, descriptor ratios."""

    match_ratio: tuple[float, ...]
    size_inlier_ratio: tuple[float, ...]
    descriptor_inlier_ratio: tuple[float, ...]


def scale_scores(
    gray: np.ndarray, config: SurfConfig, scales: tuple[float, ...] = SCALES
) -> ScaleScores:
    """Detector and descriptor scale invariance of our SURF on one image."""
    f0 = detect_and_describe(gray, config)
    match, size_ok, desc = [], [], []
    for s in scales:
        img1 = cv2.resize(gray, None, fx=1.0 / s, fy=1.0 / s, interpolation=cv2.INTER_LINEAR_EXACT)
        f1 = detect_and_describe(img1, config)
        up_xy = f1.xy.astype(np.float64) * s + OFFSET * (s - 1.0) / 2.0
        up_size = f1.size.astype(np.float64) * s
        idx, iou = match_keypoints(up_xy, up_size / 2.0, f0.xy.astype(np.float64), f0.size / 2.0)
        hit = iou >= MIN_IOU
        match.append(float(hit.sum() / max(len(f1), 1)))
        s0, s1 = f0.size[idx[hit]], up_size[hit]
        inlier = np.minimum(s0, s1) > 0.8 * np.maximum(s0, s1)
        size_ok.append(float(inlier.mean()) if inlier.size else 0.0)
        k = 1.0 / s
        xy1 = (f0.xy * k + OFFSET * (k - 1.0) / 2.0).astype(np.float32)
        h1, w1 = img1.shape
        inside = (xy1[:, 0] >= 0) & (xy1[:, 1] >= 0) & (xy1[:, 0] <= w1 - 1)
        inside &= xy1[:, 1] <= h1 - 1
        mapped = describe(img1, xy1[inside], (f0.size * k)[inside], config=config)
        nearest = _nearest_descriptor(f0.descriptors[inside], mapped.descriptors)
        desc.append(_desc_inliers(f0.take(inside), nearest) / len(f0))
    return ScaleScores(tuple(match), tuple(size_ok), tuple(desc))


def print_protocol(reference: Path) -> None:
    """Run the full protocol at hessian 100 and print ours next to OpenCV's figures."""
    figures = json.loads((reference / "opencv_figures.json").read_text())
    config = SurfConfig(hessian_threshold=100.0)
    for name, ref in figures["invariance_scores_hessian100"].items():
        gray = cv2.imread(str(reference / "images" / name), cv2.IMREAD_GRAYSCALE)
        if gray is None:
            raise FileNotFoundError(f"cannot read reference image {reference / 'images' / name}")
        rot, sc = rotation_scores(gray, config), scale_scores(gray, config)
        rows = [
            ("detector rotation match", rot.match_ratio, ref["detector_rotation_min_match_ratio"]),
            (
                "detector rotation angle",
                rot.angle_inlier_ratio,
                ref["detector_rotation_min_angle_inlier_ratio"],
            ),
            (
                "descriptor rotation",
                rot.descriptor_inlier_ratio,
                ref["descriptor_rotation_min_inlier_ratio"],
            ),
        ]
        for i, s in enumerate(SCALES):
            rows += [
                (
                    f"detector scale {s} match",
                    sc.match_ratio[i],
                    ref["detector_scale_match_ratio_at_1.5_2.0_2.5"][i],
                ),
                (
                    f"detector scale {s} size",
                    sc.size_inlier_ratio[i],
                    ref["detector_scale_size_inlier_ratio_at_1.5_2.0_2.5"][i],
                ),
                (
                    f"descriptor scale {s}",
                    sc.descriptor_inlier_ratio[i],
                    ref["descriptor_scale_inlier_ratio_at_1.5_2.0_2.5"][i],
                ),
            ]
        print(f"{name}: ours / opencv")
        for label, ours, theirs in rows:
            print(f"  {label:<28}{ours:7.3f}{theirs:7.3f}{ours - theirs:+8.3f}")
