"""How much the pose covariance understates the error: calibrated on the map's own photos.

The covariance of a PnP pose (``app.localize.pose.covariance``) propagates the inliers'
reprojection noise only. The true error is larger: RANSAC keeps the points that agree, and
the map's 3D points carry triangulation error (and the references' cameras their own), which
does not average out over the inliers. So each map measures the ratio on its own photos when
it is built, leave-one-out, each held-out photo posed as an upload would be:

1. a reference photo with a full camera is held out, and the map's points are taken without
   it: every point that at least two other references observe is triangulated again from
   those alone (rays, then Gauss-Newton, ``app.maps.feature_tracks``) and its descriptor is the mean
   of theirs; the others are dropped;
2. its strongest ``query_keypoints`` are matched to the points its ``references`` nearest
   other references observe and posed by the service's own PnP and checks
   (``app.localize.pose.estimate.solve_against``), with the raw covariance;
3. a pose the checks accept gives d^2, the squared Mahalanobis distance of the photo's known
   camera from it, for the position and for the orientation (3 degrees of freedom each).

Were the covariance honest, d^2 would follow a chi-square law with 3 degrees of freedom.
It does not, and the more inliers the worse (docs/pose.md, "Pose covariance"): the errors of the
map's points and cameras are shared by the inliers, so the evidence of N inliers is worth
fewer independent ones: the covariance is taken as (1 + c N) times the propagated one
(``app.localize.pose.covariance.inflate``), and c, for each part, is the smallest value >= 0
with sum(d_i^2 / (1 + c N_i)) = chi2_{3n}^-1(0.20) for the n held-out photos: the one-sided
80 % upper confidence bound of the chi-square scale. On a large map that is nearly the
mean-matched scale; a map of six photos, which measures it loosely, gets a larger ellipsoid,
honest where a too small one is not. A held-out photo sees its neighbours from farther than
a query between them does, so it has fewer inliers: a constant factor fitted to it would be
too small for the queries, the factor per inlier carries over. Without a calibration (fewer
than ``MIN_SAMPLES`` held-out photos posed, or a map built before it)
``app.localize.pose.covariance.DEFAULT_INFLATION`` applies.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import brentq
from scipy.stats import chi2

from app.localize.pose.covariance import mahalanobis2, rotation_error_vector
from app.localize.pose.estimate import PoseConfig, solve_against
from app.localize.pose.geometry import map_geometry
from app.maps.cameras import Camera, camera_of
from app.maps.feature_tracks import intersect_rays, max_ray_angle, rays, refine_points, reprojection
from app.maps.model import ReferenceMap
from app.maps.pose_points import PosePoints, mean_descriptors

CHI2_3_95 = 7.814728  # the 95 % quantile of chi2(3): the 95 % ellipsoid of a 3-D error
CONFIDENCE = 0.80  # of the upper bound on the scale
MIN_SAMPLES = 3  # fewer posed held-out photos: no calibration, DEFAULT_INFLATION
MAX_PHOTOS = 120  # held-out photos, evenly spread over the map's references
MAX_REPROJ_PX = 1.5  # re-triangulated observations kept (the map's own triangulation's)
MIN_ANGLE_DEG = 2.0
RAW = (0.0, 0.0)  # no inflation


@dataclass(frozen=True)
class HeldOut:
    """One held-out reference: its image id, PnP inliers, the position and rotation errors
    (map units, radians) and their squared Mahalanobis distances under the raw covariance."""

    image_id: int
    inliers: int
    position_error: float
    rotation_error: float
    d2_position: float
    d2_orientation: float


class _Photos:
    """Cameras, keypoint pixels and descriptors of the map's references, loaded as needed."""

    def __init__(self, ref_map: ReferenceMap) -> None:
        self.map = ref_map
        self.cams: dict[int, Camera] = {}
        for i in np.asarray(ref_map.image_ids):
            rec = ref_map.image(int(i))
            cam = camera_of(rec.intrinsics, rec.orientation, rec.position)
            if cam is not None:
                self.cams[int(i)] = cam
        self._feats: dict[int, tuple[np.ndarray, np.ndarray, tuple[int, int]]] = {}

    def features(self, image_id: int) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
        """(xy (N, 2) float64, descriptors (N, D) float32, (width, height)) of a reference."""
        if image_id not in self._feats:
            f = self.map.features(image_id)
            rec = self.map.image(image_id)
            self._feats[image_id] = (
                np.asarray(f.xy, np.float64),
                np.asarray(f.descriptors, np.float32),
                (int(rec.width), int(rec.height)),
            )
        return self._feats[image_id]


def points_without(photos: _Photos, held: int, ref_ids: list[int]) -> PosePoints | None:
    """The points ref_ids observe as the map would have them without photo ``held``
    (module docstring, step 1): observations and descriptors of the others only."""
    pp = photos.map.pose_points
    wanted = np.zeros(len(pp), bool)
    wanted[pp.seen_by(np.array(ref_ids))] = True
    sel = wanted[pp.obs_point] & (pp.obs_image != held) & np.isin(pp.obs_image, list(photos.cams))
    o_point, o_image, o_kp = pp.obs_point[sel], pp.obs_image[sel], pp.obs_kp[sel]
    keep = np.bincount(o_point, minlength=len(pp))[o_point] >= 2
    order = np.argsort(o_point[keep], kind="stable")
    o_point, o_image, o_kp = o_point[keep][order], o_image[keep][order], o_kp[keep][order]
    if o_point.size == 0:
        return None
    used, track = np.unique(o_point, return_inverse=True)
    images = sorted({int(i) for i in o_image})
    local = {i: n for n, i in enumerate(images)}
    cams = [photos.cams[i] for i in images]
    img = np.array([local[int(i)] for i in o_image], np.int64)
    xy = np.empty((len(o_image), 2))
    desc = np.empty((len(o_image), pp.descriptors.shape[1]), np.float32)
    for i in images:
        rows = np.flatnonzero(o_image == i)
        f_xy, f_desc, _ = photos.features(i)
        xy[rows], desc[rows] = f_xy[o_kp[rows]], f_desc[o_kp[rows]]
    dirs = rays(cams, img, xy)
    X = intersect_rays(np.stack([c.C for c in cams])[img], dirs, track, len(used))
    X = refine_points(X, cams, track, img, xy, 5)
    err, depth = reprojection(cams, X, track, img, xy)
    bad = np.zeros(len(used), bool)
    bad[track[~(np.isfinite(err) & (err <= MAX_REPROJ_PX) & (depth > 0))]] = True
    ok = ~bad & (max_ray_angle(dirs, track, len(used)) >= MIN_ANGLE_DEG)
    ok &= np.isfinite(X).all(axis=1)
    new_id = np.cumsum(ok) - 1
    obs = ok[track]
    return PosePoints(
        X[ok],
        mean_descriptors(track, desc, len(used))[ok],
        new_id[track[obs]].astype(np.int64),
        o_image[obs].astype(np.int64),
        o_kp[obs].astype(np.int32),
    )


def held_out_pose(photos: _Photos, image_id: int, config: PoseConfig) -> HeldOut | None:
    """The leave-one-out pose of one reference (module docstring), None when it has no
    camera or no accepted pose."""
    cam = photos.cams.get(image_id)
    if cam is None:
        return None
    ref_map = photos.map
    ids = np.asarray(ref_map.image_ids, np.int64)
    others = ids != image_id
    centres = np.asarray(ref_map.positions, np.float64)[others]
    order = np.argsort(np.linalg.norm(centres - cam.C, axis=1), kind="stable")
    nearest = [int(i) for i in ids[others][order[: config.references]]]
    pp = points_without(photos, image_id, nearest)
    if pp is None or len(pp) < config.min_inliers:
        return None
    xy, desc, size = photos.features(image_id)
    n = config.query_keypoints
    spacing = map_geometry(ref_map).max_spacing
    max_d = config.max_distance_factor * spacing if spacing > 0 else None
    pose, _, _, _ = solve_against(
        pp, xy[:n], desc[:n], cam.K, size, np.array(nearest), centres, max_d, RAW, config
    )  # fmt: skip
    if pose is None:
        return None
    e = pose.position - cam.C
    w = rotation_error_vector(cam.R, pose.R)
    return HeldOut(
        image_id, pose.inliers, float(np.linalg.norm(e)), float(np.linalg.norm(w)),
        mahalanobis2(e, pose.covariance[:3, :3]), mahalanobis2(w, pose.covariance[3:, 3:]),
    )  # fmt: skip


def inflation_of(inliers: np.ndarray, d2: np.ndarray, confidence: float = CONFIDENCE) -> float:
    """c >= 0, the inflation per inlier (module docstring) of held-out poses with ``inliers``
    (n,) and squared distances d2 (n,) of 3 degrees of freedom under their raw covariance;
    NaN for no finite sample."""
    d2 = np.asarray(d2, np.float64)
    ok = np.isfinite(d2)
    n_in, d2 = np.asarray(inliers, np.float64)[ok], d2[ok]
    if d2.size == 0:
        return float("nan")
    target = float(chi2.ppf(1.0 - confidence, 3 * d2.size))

    def excess(c: float) -> float:
        return float(np.sum(d2 / (1.0 + c * n_in))) - target

    if excess(0.0) <= 0.0:
        return 0.0
    hi = 1.0
    while excess(hi) > 0.0:  # sum(d2 / (1 + c N)) falls to 0 as c grows
        hi *= 10.0
    return float(brentq(excess, 0.0, hi, xtol=1e-9, rtol=1e-9))


def calibrate_pose(
    ref_map: ReferenceMap, config: PoseConfig | None = None, max_photos: int = MAX_PHOTOS
) -> dict[str, Any]:
    """The map's covariance inflation, leave-one-out (module docstring).

    Returns {"protocol", "n_photos", "n_posed", "inflation_per_inlier": {"position",
    "orientation"} (absent when fewer than MIN_SAMPLES were posed), "confidence",
    "inliers_median", "d2_position_median", "d2_orientation_median", "coverage_95_raw":
    {"position", "orientation"}, "coverage_95": the same inflated, "position_error_median"};
    {} when the map has no pose points.
    """
    cfg = config or PoseConfig()
    if len(ref_map.pose_points) == 0:
        return {}
    photos = _Photos(ref_map)
    ids = [int(i) for i in np.asarray(ref_map.image_ids) if int(i) in photos.cams]
    if len(ids) > max_photos:
        ids = [ids[int(n)] for n in np.linspace(0, len(ids) - 1, max_photos).astype(np.int64)]
    held = [h for i in ids if (h := held_out_pose(photos, i, cfg)) is not None]
    out: dict[str, Any] = {"protocol": "leave-one-out", "n_photos": len(ids), "n_posed": len(held)}
    if not held:
        return out
    d2p = np.array([h.d2_position for h in held])
    d2o = np.array([h.d2_orientation for h in held])
    n_in = np.array([h.inliers for h in held], np.float64)
    out.update(
        confidence=CONFIDENCE,
        inliers_median=float(np.median(n_in)),
        d2_position_median=float(np.median(d2p)),
        d2_orientation_median=float(np.median(d2o)),
        coverage_95_raw={
            "position": float(np.mean(d2p <= CHI2_3_95)),
            "orientation": float(np.mean(d2o <= CHI2_3_95)),
        },
        position_error_median=float(np.median([h.position_error for h in held])),
    )
    if len(held) >= MIN_SAMPLES:
        cp, co = inflation_of(n_in, d2p), inflation_of(n_in, d2o)
        out["inflation_per_inlier"] = {"position": cp, "orientation": co}
        out["coverage_95"] = {
            "position": float(np.mean(d2p <= CHI2_3_95 * (1.0 + cp * n_in))),
            "orientation": float(np.mean(d2o <= CHI2_3_95 * (1.0 + co * n_in))),
        }
    return out
