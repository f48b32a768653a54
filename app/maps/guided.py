"""Matching the SURF keypoints of two reference photos whose cameras are known.

With both cameras known, a keypoint's match must lie on its epipolar line (guided matching,
Hartley & Zisserman 2004, sec. 11.7). Each keypoint's nearest descriptors in the other photo
(exact FAISS k-NN) are filtered to those within ``epipolar_px`` of each other's epipolar line
in both photos and of the same Laplacian sign (keypoints of different sign never match: Bay
et al. 2008, sec. 4.3); the best survivor is the match when it passes Lowe's ratio test
against the second survivor and, with ``mutual``, when it picks the keypoint back.
Which photos are matched: each reference with its nearest references by camera centre among
those looking the same way (``select_pairs``), so the cost grows with the map, not its square.
"""

from __future__ import annotations

from typing import Protocol

import faiss
import numpy as np

from app.maps.cameras import Camera


class Keypoints(Protocol):
    """What matching reads of a photo's features (``ImageFeatures`` or ``Features``):
    xy (N, 2) float32 pixels, descriptors (N, D) float32 unit rows, laplacian (N,) int8."""

    @property
    def xy(self) -> np.ndarray: ...

    @property
    def descriptors(self) -> np.ndarray: ...

    @property
    def laplacian(self) -> np.ndarray: ...


def select_pairs(cams: list[Camera], n_neighbours: int, max_axis_angle_deg: float) -> np.ndarray:
    """(E, 2) int64 pairs i < j: each camera with its ``n_neighbours`` nearest cameras (centre
    distance) whose optical axes are within ``max_axis_angle_deg`` of its own; the union."""
    n = len(cams)
    if n < 2:
        return np.zeros((0, 2), np.int64)
    C = np.stack([c.C for c in cams])
    A = np.stack([c.axis for c in cams])
    dist = np.linalg.norm(C[:, None] - C[None], axis=2)
    ok = np.clip(A @ A.T, -1.0, 1.0) >= np.cos(np.radians(max_axis_angle_deg))
    np.fill_diagonal(ok, False)
    dist = np.where(ok, dist, np.inf)
    pairs = set()
    for i in range(n):
        for j in np.argsort(dist[i], kind="stable")[:n_neighbours]:
            if np.isfinite(dist[i, j]):
                pairs.add((min(i, int(j)), max(i, int(j))))
    return np.array(sorted(pairs), np.int64).reshape(-1, 2)


def neighbours_of(
    cam: Camera, others: list[Camera], n_neighbours: int, max_axis_angle_deg: float
) -> np.ndarray:
    """(<= n,) int64 indices into ``others`` of the cameras ``select_pairs`` would pair with
    ``cam``: the nearest centres among those looking within the axis angle."""
    if not others:
        return np.zeros(0, np.int64)
    C = np.stack([c.C for c in others])
    A = np.stack([c.axis for c in others])
    dist = np.linalg.norm(C - cam.C, axis=1)
    ok = np.clip(A @ cam.axis, -1.0, 1.0) >= np.cos(np.radians(max_axis_angle_deg))
    dist = np.where(ok, dist, np.inf)
    order = np.argsort(dist, kind="stable")[:n_neighbours]
    return order[np.isfinite(dist[order])].astype(np.int64)


def epipolar_distance(F: np.ndarray, xa: np.ndarray, xb: np.ndarray) -> np.ndarray:
    """(...,) distance in pixels of xb (..., 2) to the epipolar line l = F [xa, 1] of xa."""
    lines = xa @ F[:, :2].T + F[:, 2]
    num = np.abs(np.sum(lines[..., :2] * xb, axis=-1) + lines[..., 2])
    return num / np.maximum(np.hypot(lines[..., 0], lines[..., 1]), 1e-12)


def _guided_best(
    a: Keypoints, b: Keypoints, F: np.ndarray, candidates: int, epipolar_px: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each keypoint of a: (best b index or -1, d1, d2) squared descriptor distances.

    d2 is the second epipolar-consistent candidate's distance, or the k-th neighbour's when
    only one is consistent (a lower bound on any candidate outside the list: stricter).
    """
    k = min(candidates, len(b.xy))
    index = faiss.IndexFlatL2(b.descriptors.shape[1])
    index.add(np.ascontiguousarray(b.descriptors, np.float32))
    previous = faiss.omp_get_max_threads()
    faiss.omp_set_num_threads(1)  # pairs run in parallel instead (triangulate_map)
    try:
        dist, nn = index.search(np.ascontiguousarray(a.descriptors, np.float32), k)
    finally:
        faiss.omp_set_num_threads(previous)
    xa = np.repeat(np.asarray(a.xy, np.float64)[:, None, :], k, axis=1)
    xb = np.asarray(b.xy, np.float64)[nn]
    ok = epipolar_distance(F, xa, xb) <= epipolar_px
    ok &= epipolar_distance(F.T, xb, xa) <= epipolar_px
    ok &= np.asarray(a.laplacian)[:, None] == np.asarray(b.laplacian)[nn]
    rows = np.arange(len(a.xy))
    has1 = ok.any(axis=1)
    j1 = np.argmax(ok, axis=1)
    ok[rows, j1] = False
    has2 = ok.any(axis=1)
    j2 = np.argmax(ok, axis=1)
    best = np.where(has1, nn[rows, j1], -1)
    d1 = np.where(has1, dist[rows, j1], np.inf)
    d2 = np.where(has2, dist[rows, j2], dist[:, -1])
    return best, d1, d2


def guided_matches(
    a: Keypoints,
    b: Keypoints,
    F: np.ndarray,
    ratio: float = 0.8,
    candidates: int = 32,
    epipolar_px: float = 1.5,
    mutual: bool = True,
) -> np.ndarray:
    """(M, 2) int64 keypoint pairs (index in a, index in b) consistent with F (x_b^T F x_a = 0).

    See the module docstring; ``ratio`` is on distances, ``candidates`` the k of the k-NN.
    """
    if len(a.xy) < 2 or len(b.xy) < 2:
        return np.zeros((0, 2), np.int64)
    best, d1, d2 = _guided_best(a, b, F, candidates, epipolar_px)
    keep = (best >= 0) & (d1 < ratio**2 * d2)  # squared distances
    if mutual:
        back, _, _ = _guided_best(b, a, F.T, candidates, epipolar_px)
        keep &= back[np.maximum(best, 0)] == np.arange(len(a.xy))
    ia = np.flatnonzero(keep)
    return np.stack([ia, best[ia]], axis=1).astype(np.int64)
