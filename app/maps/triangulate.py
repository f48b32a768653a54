"""3D points of a map from its reference photos' SURF keypoints and known cameras.

Every reference with a full camera (intrinsics and orientation) is matched with its nearest
references under their known epipolar geometry (``app.maps.guided``), the matches are chained
into tracks and triangulated (``app.maps.feature_tracks``). Each point keeps the keypoints (photo,
keypoint index) that observe it, so its descriptor is theirs: the query's keypoints match it
directly, and PnP gets pixel-exact 2D-3D correspondences (``app.localize.pose.estimate``).

Defaults were measured on Strecha's fountain-P11 and Herz-Jesus-P8 at 1536x1024 and on the
synthetic paper scene: 2 neighbours within 60 degrees of viewing direction already connect
every overlapping pair through the tracks; the epipolar test does the work (ratio 0.7-1.0,
8-128 candidates and 0.75-3 px all give the same accuracy); the point filters (1-3 px,
0.5-5 degrees) make no measurable difference.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from app.maps.cameras import Camera, fundamental, project
from app.maps.feature_tracks import PointCloud, Tracks, build_tracks, triangulate_tracks
from app.maps.guided import Keypoints, guided_matches, neighbours_of, select_pairs


@dataclass(frozen=True)
class TriangulationConfig:
    """Pair selection, guided matching and point filtering.

    n_neighbours: each reference is matched with its n nearest references (camera centres)
        among those whose optical axis is within max_axis_angle_deg of its own.
    ratio: Lowe's ratio (distances) between the best and second best epipolar-consistent
        candidate; mutual: the match must also be the other keypoint's best candidate;
        candidates: nearest descriptors (exact k-NN) among which the epipolar test picks.
    epipolar_px: largest distance of a keypoint to its match's epipolar line, both ways.
    max_reproj_px: largest reprojection error of a kept observation (pixels).
    min_angle_deg: smallest triangulation angle (largest angle between two observing rays).
    gn_iterations: Gauss-Newton steps of the non-linear triangulation.
    """

    n_neighbours: int = 2
    max_axis_angle_deg: float = 60.0
    ratio: float = 0.8
    mutual: bool = True
    candidates: int = 32
    epipolar_px: float = 1.5
    max_reproj_px: float = 1.5
    min_angle_deg: float = 2.0
    gn_iterations: int = 5

    def __post_init__(self) -> None:
        if self.n_neighbours < 1:
            raise ValueError(f"n_neighbours must be >= 1, got {self.n_neighbours}")
        if self.candidates < 2:
            raise ValueError(f"candidates must be >= 2, got {self.candidates}")
        if not 0.0 < self.ratio <= 1.0:
            raise ValueError(f"ratio must be in (0, 1], got {self.ratio}")
        for name in ("epipolar_px", "max_reproj_px", "max_axis_angle_deg"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.min_angle_deg < 0 or self.gn_iterations < 0:
            raise ValueError("min_angle_deg and gn_iterations must be >= 0")


def _matches(a: Keypoints, b: Keypoints, ca: Camera, cb: Camera, cfg: TriangulationConfig):
    F = fundamental(ca, cb)
    return guided_matches(a, b, F, cfg.ratio, cfg.candidates, cfg.epipolar_px, cfg.mutual)


def triangulate_map(
    cams: list[Camera],
    feats: list[Keypoints],
    config: TriangulationConfig | None = None,
    progress: Callable[[int, int], None] | None = None,
    workers: int | None = None,
) -> PointCloud:
    """3D points of photos with known cameras (one entry per photo in cams and feats).

    Pairs are matched on ``workers`` threads (default: the cores), each search on one
    thread: FAISS and numpy release the GIL. progress(done, total) follows the pairs.
    """
    cfg = config or TriangulationConfig()
    if len(cams) != len(feats):
        raise ValueError(f"got {len(cams)} cameras and {len(feats)} feature sets")
    pairs = select_pairs(cams, cfg.n_neighbours, cfg.max_axis_angle_deg)

    def match(pair: np.ndarray) -> np.ndarray:
        i, j = int(pair[0]), int(pair[1])
        return _matches(feats[i], feats[j], cams[i], cams[j], cfg)

    matches = []
    with ThreadPoolExecutor(max(1, workers or os.cpu_count() or 1)) as pool:
        for n, m in enumerate(pool.map(match, pairs), 1):
            matches.append(m)
            if progress is not None:
                progress(n, len(pairs))
    tracks = build_tracks([len(f.xy) for f in feats], pairs, matches)
    if tracks.track.size == 0:
        return PointCloud.empty()
    xy = [np.asarray(f.xy) for f in feats]
    return triangulate_tracks(
        cams, xy, tracks, cfg.max_reproj_px, cfg.min_angle_deg, cfg.gn_iterations
    )


@dataclass(frozen=True)
class AddedPoints:
    """What adding one photo (index 0 below) contributes to the map's points.

    cloud: new points triangulated with its neighbours; its obs_image indexes
    [the new photo, *neighbours]. attach_point (A,) int64 existing points the new photo also
    observes, at its keypoints attach_kp (A,) int64.
    """

    cloud: PointCloud
    attach_point: np.ndarray
    attach_kp: np.ndarray


def triangulate_added(
    cam: Camera,
    feats: Keypoints,
    others: list[Camera],
    other_feats: Callable[[int], Keypoints],
    observed: Callable[[int], tuple[np.ndarray, np.ndarray]],
    xyz: np.ndarray,
    config: TriangulationConfig | None = None,
) -> tuple[AddedPoints, np.ndarray]:
    """Points a photo with a known camera adds to a map, and its neighbours (indices into
    ``others``, the map's cameras).

    other_feats(i): features of others[i]; observed(i): (keypoint indices (n,), point indices
    (n,)) of the existing points others[i] observes (-1 where a point may not be extended);
    xyz (P, 3): the existing points. A track through a keypoint that already observes a point
    extends that point when the point reprojects within ``max_reproj_px`` of the new photo's
    keypoint; the other tracks are triangulated as new points.
    """
    cfg = config or TriangulationConfig()
    nbrs = neighbours_of(cam, others, cfg.n_neighbours, cfg.max_axis_angle_deg)
    e = np.zeros(0, np.int64)
    if nbrs.size == 0:
        return AddedPoints(PointCloud.empty(), e, e), nbrs
    nf = [other_feats(int(i)) for i in nbrs]
    ncam = [others[int(i)] for i in nbrs]
    pairs = np.array([[0, n + 1] for n in range(len(nbrs))], np.int64)
    matches = [_matches(feats, f, cam, c, cfg) for f, c in zip(nf, ncam, strict=True)]
    tracks = build_tracks([len(feats.xy), *(len(f.xy) for f in nf)], pairs, matches)
    if tracks.track.size == 0:
        return AddedPoints(PointCloud.empty(), e, e), nbrs
    # existing point of each observation (-2: none; -1: a point that may not be extended)
    point_of = np.full(len(tracks.track), -2, np.int64)
    for n, i in enumerate(nbrs):
        kp, pt = observed(int(i))
        lookup = np.full(len(nf[n].xy), -2, np.int64)
        lookup[np.asarray(kp, np.int64)] = pt
        sel = tracks.image == n + 1
        point_of[sel] = lookup[tracks.kp[sel]]
    n_tracks = tracks.n_tracks
    linked = np.zeros(n_tracks, bool)
    linked[tracks.track[point_of != -2]] = True
    a_pt, a_kp = _attachments(cam, feats, tracks, point_of, xyz, cfg.max_reproj_px)
    fresh = ~linked[tracks.track]
    _, renumbered = np.unique(tracks.track[fresh], return_inverse=True)
    sub = Tracks(renumbered.astype(np.int64), tracks.image[fresh], tracks.kp[fresh])
    cloud = PointCloud.empty()
    if sub.track.size:
        xy = [np.asarray(feats.xy), *(np.asarray(f.xy) for f in nf)]
        cloud = triangulate_tracks(
            [cam, *ncam], xy, sub, cfg.max_reproj_px, cfg.min_angle_deg, cfg.gn_iterations
        )
    return AddedPoints(cloud, a_pt, a_kp), nbrs


def _attachments(
    cam: Camera,
    feats: Keypoints,
    tracks: Tracks,
    point_of: np.ndarray,
    xyz: np.ndarray,
    max_reproj_px: float,
) -> tuple[np.ndarray, np.ndarray]:
    """(existing points (A,), keypoints of the new photo (A,)) of tracks through a keypoint
    that observes an extendable point, where that point reprojects onto the new keypoint."""
    new_kp = np.full(tracks.n_tracks, -1, np.int64)
    mine = tracks.image == 0
    new_kp[tracks.track[mine]] = tracks.kp[mine]
    sel = (point_of >= 0) & (new_kp[tracks.track] >= 0)
    pt, kp = point_of[sel], new_kp[tracks.track[sel]]
    if pt.size == 0:
        e = np.zeros(0, np.int64)
        return e, e
    uv, z = project(cam, xyz[pt])
    err = np.linalg.norm(uv - np.asarray(feats.xy, np.float64)[kp], axis=1)
    ok = np.isfinite(err) & (err <= max_reproj_px) & (z > 0)
    pt, kp, err = pt[ok], kp[ok], err[ok]
    # one point per keypoint and one keypoint per point: the closest reprojection wins
    order = np.argsort(err, kind="stable")
    _, first_kp = np.unique(kp[order], return_index=True)
    order = order[np.sort(first_kp)]
    _, first_pt = np.unique(pt[order], return_index=True)
    order = order[np.sort(first_pt)]
    return pt[order].astype(np.int64), kp[order].astype(np.int64)
