"""Feature tracks (one scene point's keypoints across photos; not a robot's track) and their
triangulation with known cameras.

Pairwise matches are chained into tracks (connected components of the graph whose nodes are
keypoints and whose edges are matches); each track is triangulated by the least-squares
intersection of its rays, then refined by Gauss-Newton on the reprojection error (Hartley &
Zisserman 2004, sec. 12). Observations behind a camera or reprojecting farther than a
threshold are dropped and the rest re-triangulated; a point is kept with at least two
observations and a large enough triangulation angle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from app.maps.cameras import Camera, project


@dataclass(frozen=True)
class Tracks:
    """Observations grouped into tracks, sorted by track then image, all (O,) int64:
    track (0..T-1), image (index into the photos given), kp (keypoint index in that photo)."""

    track: np.ndarray
    image: np.ndarray
    kp: np.ndarray

    @property
    def n_tracks(self) -> int:
        return int(self.track.max()) + 1 if self.track.size else 0


@dataclass(frozen=True)
class PointCloud:
    """Triangulated points and the keypoints observing them.

    xyz (P, 3) float64 world points; obs_point (O,) int64 in 0..P-1, sorted; obs_image (O,)
    int64 index of the observing photo (order of the cameras given); obs_kp (O,) int64 keypoint
    index in that photo's features (a photo observes a point at most once); reproj_px (P,)
    float64 largest reprojection error of the point's observations; angle_deg (P,) float64
    triangulation angle (largest angle between two of its rays).
    """

    xyz: np.ndarray
    obs_point: np.ndarray
    obs_image: np.ndarray
    obs_kp: np.ndarray
    reproj_px: np.ndarray
    angle_deg: np.ndarray

    def __len__(self) -> int:
        return int(self.xyz.shape[0])

    @staticmethod
    def empty() -> PointCloud:
        e = np.zeros(0, np.int64)
        return PointCloud(np.zeros((0, 3)), e, e, e, np.zeros(0), np.zeros(0))


def build_tracks(n_keypoints: list[int], pairs: np.ndarray, matches: list[np.ndarray]) -> Tracks:
    """Tracks of pairwise matches ((E, 2) photo pairs, one (M_e, 2) keypoint array each).

    A track holding two keypoints of one photo loses that photo's observations (its matches
    disagree there); tracks left with fewer than two photos are dropped.
    """
    offset = np.concatenate([[0], np.cumsum(n_keypoints)]).astype(np.int64)
    src = [offset[i] + m[:, 0] for (i, _), m in zip(pairs, matches, strict=True)]
    dst = [offset[j] + m[:, 1] for (_, j), m in zip(pairs, matches, strict=True)]
    if sum(len(s) for s in src) == 0:
        e = np.zeros(0, np.int64)
        return Tracks(e, e, e)
    u, v = np.concatenate(src), np.concatenate(dst)
    n_nodes = int(offset[-1])
    graph = coo_matrix((np.ones(len(u)), (u, v)), shape=(n_nodes, n_nodes))
    _, label = connected_components(graph, directed=False)
    nodes = np.unique(np.concatenate([u, v]))
    track = label[nodes]
    image = np.searchsorted(offset, nodes, side="right") - 1
    kp = nodes - offset[image]
    key = track * len(n_keypoints) + image  # drop (track, photo) groups of > 1 keypoint
    _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    single = cnt[inv] == 1
    track, image, kp = track[single], image[single], kp[single]
    _, tinv, tcnt = np.unique(track, return_inverse=True, return_counts=True)
    keep = tcnt[tinv] >= 2
    _, track = np.unique(tinv[keep], return_inverse=True)  # renumber 0..T-1
    image, kp = image[keep], kp[keep]
    order = np.lexsort((image, track))
    return Tracks(track[order].astype(np.int64), image[order], kp[order])


def rays(cams: list[Camera], image: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(O, 3) unit world directions of the rays through pixels xy (O, 2) of photos image (O,)."""
    Kinv = np.stack([np.linalg.inv(c.K) for c in cams])[image]
    R = np.stack([c.R for c in cams])[image]
    h = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    d = np.einsum("oij,oj->oi", R, np.einsum("oij,oj->oi", Kinv, h))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def solve3(A: np.ndarray, b: np.ndarray, fill: float = 0.0, rcond: float = 1e-9) -> np.ndarray:
    """(T, 3) solutions of T symmetric 3x3 systems A x = b; ``fill`` where A is not finite or
    ill-conditioned (smallest eigenvalue below rcond times the largest)."""
    out = np.full(b.shape, fill, np.float64)
    ok = np.isfinite(A).all(axis=(1, 2)) & np.isfinite(b).all(axis=1)
    if ok.any():
        w = np.linalg.eigvalsh(A[ok])
        idx = np.flatnonzero(ok)[w[:, 0] > rcond * np.maximum(w[:, -1], 1e-300)]
        out[idx] = np.linalg.solve(A[idx], b[idx][:, :, None])[:, :, 0]
    return out


def intersect_rays(
    centres: np.ndarray, dirs: np.ndarray, obs_track: np.ndarray, n_tracks: int
) -> np.ndarray:
    """(T, 3) least-squares intersection of each track's rays (NaN for parallel rays).

    Minimises sum ||(I - d d^T)(X - C)||^2: sum (I - d d^T) X = sum (I - d d^T) C per track.
    """
    P = np.eye(3)[None] - dirs[:, :, None] * dirs[:, None, :]
    A = np.zeros((n_tracks, 3, 3))
    b = np.zeros((n_tracks, 3))
    np.add.at(A, obs_track, P)
    np.add.at(b, obs_track, np.einsum("oij,oj->oi", P, centres))
    return solve3(A, b, fill=np.nan)


def refine_points(
    X: np.ndarray,
    cams: list[Camera],
    obs_track: np.ndarray,
    obs_image: np.ndarray,
    xy: np.ndarray,
    iterations: int,
) -> np.ndarray:
    """(T, 3) points after Gauss-Newton steps on the squared reprojection error (H&Z 12.1)."""
    K = np.stack([c.K for c in cams])[obs_image]
    Rt = np.stack([c.R.T for c in cams])[obs_image]
    C = np.stack([c.C for c in cams])[obs_image]
    M = np.einsum("oij,ojk->oik", K, Rt)  # homogeneous pixel = M (X - C)
    X = X.copy()
    for _ in range(iterations):
        h = np.einsum("oij,oj->oi", M, X[obs_track] - C)
        z = h[:, 2:3]
        r = h[:, :2] / z - xy
        # d(h_xy / h_z) / dX = (M_xy - (h_xy / h_z) M_z) / h_z
        J = (M[:, :2, :] - (h[:, :2] / z)[:, :, None] * M[:, 2:3, :]) / z[:, :, None]
        JtJ = np.zeros((len(X), 3, 3))
        Jtr = np.zeros((len(X), 3))
        np.add.at(JtJ, obs_track, np.einsum("oki,okj->oij", J, J))
        np.add.at(Jtr, obs_track, np.einsum("oki,ok->oi", J, r))
        X -= solve3(JtJ, Jtr)
    return X


def max_ray_angle(dirs: np.ndarray, obs_track: np.ndarray, n_tracks: int) -> np.ndarray:
    """(T,) degrees: the largest angle between two rays of each track (obs sorted by track)."""
    lengths = np.bincount(obs_track, minlength=n_tracks)
    starts = np.concatenate([[0], np.cumsum(lengths)])
    best = np.zeros(n_tracks)
    for length in np.unique(lengths):
        if length < 2:
            continue
        t = np.flatnonzero(lengths == length)
        D = dirs[starts[t][:, None] + np.arange(length)[None]]  # (t, L, 3)
        cos = np.einsum("tai,tbi->tab", D, D).min(axis=(1, 2))
        best[t] = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return best


def reprojection(
    cams: list[Camera], X: np.ndarray, obs_track: np.ndarray, obs_image: np.ndarray, xy: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(error px (O,), depth (O,)) of each observation of the points X (T, 3)."""
    err = np.full(len(obs_track), np.inf)
    depth = np.full(len(obs_track), -1.0)
    for i in np.unique(obs_image):
        sel = np.flatnonzero(obs_image == i)
        uv, z = project(cams[int(i)], X[obs_track[sel]])
        err[sel] = np.linalg.norm(uv - xy[sel], axis=1)
        depth[sel] = z
    return err, depth


def triangulate_tracks(
    cams: list[Camera],
    xy_of: list[np.ndarray],
    tracks: Tracks,
    max_reproj_px: float,
    min_angle_deg: float,
    iterations: int,
) -> PointCloud:
    """Triangulate tracks (keypoint positions xy_of[i] (N_i, 2) per photo) and keep the
    reliable points: two rounds of triangulation, dropping observations behind the camera or
    farther than ``max_reproj_px``; points below ``min_angle_deg`` or failing again are dropped.
    """
    all_xy = np.concatenate([np.asarray(x, np.float64).reshape(-1, 2) for x in xy_of])
    offset = np.concatenate([[0], np.cumsum([len(x) for x in xy_of])]).astype(np.int64)
    obs_track, obs_image, obs_kp = tracks.track, tracks.image, tracks.kp
    centres_of = np.stack([c.C for c in cams])
    for round_ in range(2):
        n_tracks = int(obs_track.max()) + 1 if obs_track.size else 0
        xy = all_xy[offset[obs_image] + obs_kp]
        dirs = rays(cams, obs_image, xy)
        X = intersect_rays(centres_of[obs_image], dirs, obs_track, n_tracks)
        X = refine_points(X, cams, obs_track, obs_image, xy, iterations)
        err, depth = reprojection(cams, X, obs_track, obs_image, xy)
        good = np.isfinite(err) & (err <= max_reproj_px) & (depth > 0)
        if round_ == 0:
            cnt = np.bincount(obs_track[good], minlength=n_tracks)
            keep = good & (cnt[obs_track] >= 2)
            _, obs_track = np.unique(obs_track[keep], return_inverse=True)
            obs_image, obs_kp = obs_image[keep], obs_kp[keep]
            if obs_track.size == 0:
                return PointCloud.empty()
    bad = np.zeros(n_tracks, bool)
    bad[obs_track[~good]] = True
    angle = max_ray_angle(dirs, obs_track, n_tracks)
    keep_pt = ~bad & (angle >= min_angle_deg) & np.isfinite(X).all(axis=1)
    worst = np.zeros(n_tracks)
    np.maximum.at(worst, obs_track, np.where(np.isfinite(err), err, 0.0))
    new_id = np.cumsum(keep_pt) - 1
    sel = keep_pt[obs_track]
    return PointCloud(
        xyz=X[keep_pt],
        obs_point=new_id[obs_track[sel]].astype(np.int64),
        obs_image=obs_image[sel].astype(np.int64),
        obs_kp=obs_kp[sel].astype(np.int64),
        reproj_px=worst[keep_pt],
        angle_deg=angle[keep_pt],
    )
