"""Making a map's pose points: at build and rebuild from every photo, at an add for one photo.

Only photos with a full camera (intrinsics and orientation) take part; a map with fewer than
two of them has no pose points (its answers then carry no pose).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from app.maps.cameras import Camera, camera_of
from app.maps.feature_tracks import PointCloud
from app.maps.guided import Keypoints
from app.maps.pose_points import (
    AddedPart,
    PosePoints,
    mean_descriptors,
    sort_observations,
    without_images,
    write_added,
    write_arrays,
)
from app.maps.triangulate import TriangulationConfig, triangulate_added, triangulate_map
from app.progress import ProgressFn


def row_camera(row: Any) -> Camera | None:
    """The camera of an ``images`` row (``app.maps.db.ImageRow``), None when not full."""
    if row.fx is None or row.qw is None:
        return None
    k = np.array([row.fx, row.fy, row.cx, row.cy], np.float64)
    q = np.array([row.qw, row.qx, row.qy, row.qz], np.float64)
    return camera_of(k, q, np.array([row.x, row.y, row.z], np.float64))


def source_cameras(source: Any) -> list[Camera | None]:
    """The camera of every photo of a ``MapSource`` (None where not full)."""
    return [camera_of(im.intrinsics, im.orientation, im.position) for im in source.images]


def _descriptors_of(cloud: PointCloud, feats: Sequence[Keypoints]) -> np.ndarray:
    """(O, D) float32 descriptor of each observation's keypoint (cloud.obs_image indexes feats)."""
    offset = np.concatenate([[0], np.cumsum([len(f.xy) for f in feats])]).astype(np.int64)
    desc = np.concatenate([np.asarray(f.descriptors, np.float32) for f in feats])
    return desc[offset[cloud.obs_image] + cloud.obs_kp]


def cloud_points(
    cloud: PointCloud, image_ids: np.ndarray, feats: Sequence[Keypoints]
) -> PosePoints:
    """PosePoints of a cloud whose obs_image indexes ``image_ids`` (M,) and ``feats``."""
    desc = mean_descriptors(cloud.obs_point, _descriptors_of(cloud, feats), len(cloud))
    ids = np.asarray(image_ids, np.int64)
    return sort_observations(
        PosePoints(cloud.xyz, desc, cloud.obs_point, ids[cloud.obs_image], cloud.obs_kp)
    )


def build_pose_points(
    image_ids: Sequence[int],
    feats: Sequence[Keypoints],
    cams: Sequence[Camera | None],
    dim: int,
    progress: ProgressFn | None = None,
    config: TriangulationConfig | None = None,
) -> PosePoints:
    """Triangulated points of the photos that have a camera (all three sequences aligned);
    ``progress(done, total)`` reports the reference pairs matched."""
    sel = [n for n, c in enumerate(cams) if c is not None]
    if len(sel) < 2:
        return PosePoints.empty(dim)
    cloud = triangulate_map(
        [cams[n] for n in sel],  # type: ignore[misc]
        [feats[n] for n in sel],
        config,
        progress,
    )
    ids = np.asarray(image_ids, np.int64)[sel]
    return cloud_points(cloud, ids, [feats[n] for n in sel])


def added_part(
    snapshot: Any, image_id: int, feats: Keypoints, cam: Camera | None
) -> AddedPart | None:
    """What a photo added to ``snapshot`` (an ``app.maps.snapshot.Map``) contributes to its
    pose points: new points with its neighbours, and base points it also observes."""
    if cam is None:
        return None
    refs: list[tuple[int, Camera]] = []
    for i in snapshot.image_ids:
        c = row_camera(snapshot._rows[int(i)])
        if c is not None and int(i) != int(image_id):
            refs.append((int(i), c))
    if not refs:
        return None
    pp: PosePoints = snapshot.pose_points
    n_base = int(snapshot.pose_base_count)

    def observed(n: int) -> tuple[np.ndarray, np.ndarray]:
        kp, pt = pp.observations_of(refs[n][0])
        return kp, np.where(pt < n_base, pt, -1)  # points of other added photos stay as they are

    added, nbrs = triangulate_added(
        cam,
        feats,
        [c for _, c in refs],
        lambda n: snapshot.image_features(refs[n][0]),
        observed,
        pp.xyz,
    )
    ids = np.array([int(image_id), *(refs[int(n)][0] for n in nbrs)], np.int64)
    all_feats = [feats, *(snapshot.image_features(int(i)) for i in ids[1:])]
    return AddedPart(
        int(image_id),
        snapshot._base.name,
        cloud_points(added.cloud, ids, all_feats),
        added.attach_point,
        added.attach_kp.astype(np.int32),
    )


def with_mean_descriptors(pp: PosePoints, feats: dict[int, Keypoints]) -> PosePoints:
    """The same points, each descriptor the renormalised mean of its observations'."""
    desc = np.zeros((len(pp.obs_point), pp.descriptors.shape[1]), np.float32)
    for image_id in np.unique(pp.obs_image):
        lo, hi = np.searchsorted(pp.obs_image, [image_id, image_id + 1])
        desc[lo:hi] = np.asarray(feats[int(image_id)].descriptors)[pp.obs_kp[lo:hi]]
    d = mean_descriptors(pp.obs_point, desc, len(pp))
    return PosePoints(pp.xyz, d, pp.obs_point, pp.obs_image, pp.obs_kp)


def store_added_points(
    map_dir: Any,
    snapshot: Any,
    image_id: int,
    feats: Keypoints,
    intrinsics: np.ndarray | None,
    orientation: np.ndarray | None,
    position: np.ndarray,
) -> None:
    """Triangulate what a photo being added contributes and write it beside its features
    (before its row commits: an acknowledged add has its points)."""
    part = added_part(snapshot, image_id, feats, camera_of(intrinsics, orientation, position))
    if part is not None:
        write_added(map_dir, part)


def base_pose_points(
    map_dir: Any, gen: str, snapshot: Any, entries: list[tuple[int, Any]], dim: int, keep: bool
) -> dict[str, Any]:
    """Write the pose points of a new base generation ``gen`` of ``snapshot``'s map; returns
    their manifest file entries. ``keep``: the features are unchanged (a compaction), so the
    snapshot's points carry over without the observations of removed images; otherwise
    (a rebuild) they are triangulated again from ``entries`` (image id, features). Either way
    each point's descriptor is the mean over all its observations, those of photos added since
    the last base generation included."""
    ids = [int(i) for i, _ in entries]
    if keep and not len(snapshot.pose_points):
        pp = snapshot.pose_points  # none to carry (a big map's features stay on disk)
    elif keep:
        pp = with_mean_descriptors(
            without_images(snapshot.pose_points, np.array(ids, np.int64)), dict(entries)
        )
    else:
        cams = [row_camera(snapshot._rows[i]) for i in ids]
        pp = build_pose_points(ids, [f for _, f in entries], cams, dim)
    return write_arrays(map_dir, gen, pp)
