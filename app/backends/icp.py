"""Iterative closest point: rigid point-to-point alignment (Besl & McKay 1992).

Each iteration pairs every source point with its nearest target point (KD-tree), then solves
the best rotation and translation of those pairs in closed form by SVD of their cross-
covariance (Arun et al. 1987 / Kabsch, with the reflection fix), and applies it; it stops when
the mean squared pair distance improves by less than ``tolerance`` (relative) or after
``max_iterations``. Optionally pairs farther than ``max_pair_distance`` are left out of the
fit, so that parts of one set that the other never saw do not pull the alignment.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree


@dataclass(frozen=True)
class IcpConfig:
    """ICP parameters (Besl & McKay 1992, Section III.C: iterate to a threshold)."""

    max_iterations: int = 30
    tolerance: float = 1e-6  # relative improvement of the mean squared error that stops it
    max_pair_distance: float | None = None  # map units; None = use every pair

    def __post_init__(self) -> None:
        if self.max_iterations < 1:
            raise ValueError(f"max_iterations must be >= 1, got {self.max_iterations}")
        if not self.tolerance >= 0:
            raise ValueError(f"tolerance must be >= 0, got {self.tolerance}")
        if self.max_pair_distance is not None and not self.max_pair_distance > 0:
            raise ValueError(f"max_pair_distance must be > 0 or None, got {self.max_pair_distance}")


@dataclass(frozen=True)
class IcpResult:
    """Result of aligning a source set to a target set.

    rotation: (3, 3) float64, translation: (3,) float64, such that aligned = source @ R.T + t.
    aligned: (N, 3) float64 the transformed source. rmse: float, root mean squared distance of
    every aligned source point to its nearest target point. iterations: int. converged: bool.
    """

    rotation: np.ndarray
    translation: np.ndarray
    aligned: np.ndarray
    rmse: float
    iterations: int
    converged: bool


def best_rigid_transform(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R (3, 3), t (3,)) minimising sum ||R src_i + t - dst_i||^2 over paired (N, 3) sets.

    Closed form by SVD of the cross-covariance of the centred sets; det(R) = +1 is enforced
    (a reflection is never returned). Needs N >= 1; with N < 3 the rotation is not unique.
    """
    mu_s = src.mean(axis=0)
    mu_d = dst.mean(axis=0)
    h = (src - mu_s).T @ (dst - mu_d)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    fix = np.diag([1.0, 1.0, d if d != 0 else 1.0])
    rot = vt.T @ fix @ u.T
    return rot, mu_d - rot @ mu_s


def icp(
    source: np.ndarray,
    target: np.ndarray | cKDTree,
    config: IcpConfig | None = None,
) -> IcpResult:
    """Align ``source`` (N, 3) to ``target`` ((M, 3) array, or a cKDTree built on it).

    Passing a prebuilt cKDTree lets many sources be aligned to one target cheaply.
    Raises ValueError for empty sets.
    """
    cfg = config or IcpConfig()
    src = np.asarray(source, dtype=np.float64)
    tree = target if isinstance(target, cKDTree) else cKDTree(np.asarray(target, np.float64))
    if src.ndim != 2 or src.shape[1] != 3 or len(src) == 0:
        raise ValueError(f"source must be a non-empty (N, 3) array, got shape {src.shape}")
    if tree.n == 0:
        raise ValueError("target point set is empty")
    tgt = tree.data

    rot = np.eye(3)
    trans = np.zeros(3)
    current = src.copy()
    converged = False
    iterations = 0
    dist, idx = tree.query(current, k=1)
    keep = _inliers(dist, cfg.max_pair_distance)
    prev_mse = float(np.mean(dist[keep] ** 2))
    for step in range(1, cfg.max_iterations + 1):
        iterations = step
        r_step, t_step = best_rigid_transform(current[keep], tgt[idx[keep]])
        current = current @ r_step.T + t_step
        rot = r_step @ rot
        trans = r_step @ trans + t_step
        dist, idx = tree.query(current, k=1)
        keep = _inliers(dist, cfg.max_pair_distance)
        mse = float(np.mean(dist[keep] ** 2))  # of the pairs the next step fits
        if prev_mse - mse <= cfg.tolerance * prev_mse or mse == 0.0:
            converged = True
            break
        prev_mse = mse
    return IcpResult(
        rotation=rot,
        translation=trans,
        aligned=current,
        rmse=float(np.sqrt(np.mean(dist**2))),
        iterations=iterations,
        converged=converged,
    )


def _inliers(dist: np.ndarray, max_pair_distance: float | None) -> np.ndarray:
    """(N,) bool pairs used by the fit: those within max_pair_distance (all if < 3 are)."""
    if max_pair_distance is None:
        return np.ones(len(dist), dtype=bool)
    keep = dist <= max_pair_distance
    return keep if keep.sum() >= 3 else np.ones(len(dist), dtype=bool)
