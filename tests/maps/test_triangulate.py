"""Cameras, guided matching, tracks and triangulation on seeded synthetic views."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from app.maps.cameras import Camera, camera_of, fundamental, project, scale_intrinsics
from app.maps.feature_tracks import PointCloud, build_tracks
from app.maps.guided import guided_matches, neighbours_of, select_pairs
from app.maps.triangulate import TriangulationConfig, triangulate_added, triangulate_map
from app.rotations import rotation_angle_deg


def truth_of(cloud: PointCloud, truth: list[np.ndarray]) -> np.ndarray:
    """(P,) the world point of each cloud point's first observation (-1: a foreign keypoint)."""
    first = np.searchsorted(cloud.obs_point, np.arange(len(cloud)))
    pairs = zip(cloud.obs_image[first], cloud.obs_kp[first], strict=True)
    return np.array([truth[i][k] for i, k in pairs], np.int64)


def test_projection_and_epipolar_constraint(views: Any) -> None:
    a, b = views.cams[0], views.cams[3]
    ua, za = project(a, views.points[:50])
    ub, zb = project(b, views.points[:50])
    assert (za > 0).all() and (zb > 0).all()
    F = fundamental(a, b)
    ha = np.c_[ua, np.ones(50)]
    hb = np.c_[ub, np.ones(50)]
    residual = np.einsum("ni,ij,nj->n", hb, F, ha) / np.linalg.norm(F @ ha.T, axis=0)[:2].mean()
    assert np.abs(residual).max() < 1e-6
    # a point of a's image at another depth still lies on the same epipolar line in b
    assert np.abs(np.einsum("i,ij,j->", hb[0], F, ha[0])) < 1e-9


def test_camera_of_and_pixel_centre_scaling() -> None:
    assert camera_of(None, np.array([1.0, 0, 0, 0]), np.zeros(3)) is None
    assert camera_of(np.array([500.0, 500, 319.5, 239.5]), None, np.zeros(3)) is None
    cam = camera_of(np.array([500.0, 500, 319.5, 239.5]), np.array([2.0, 0, 0, 0]), np.ones(3))
    assert cam is not None
    np.testing.assert_allclose(cam.R, np.eye(3))  # quaternion normalised
    # halving a 640x480 photo: the centre pixel (319.5, 239.5) maps to (159.5, 119.5)
    np.testing.assert_allclose(
        scale_intrinsics(np.array([500.0, 500, 319.5, 239.5]), 0.5), [250, 250, 159.5, 119.5]
    )
    R = cam.R
    c, s = np.cos(np.radians(0.01)), np.sin(np.radians(0.01))
    assert rotation_angle_deg(R, R @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])) == pytest.approx(
        0.01, rel=1e-6
    )


def test_pairs_are_nearest_cameras_looking_the_same_way(views: Any) -> None:
    pairs = select_pairs(views.cams, 2, 60.0)
    # cameras 1.5 m apart on a line: each with its two nearest (ties in index order)
    assert {(int(i), int(j)) for i, j in pairs} == {(0, 1), (0, 2), (1, 2), (2, 3), (2, 4), (3, 4)}
    back = Camera(views.K, -views.cams[0].R, views.cams[0].C + 0.1)  # looking away
    assert back.axis @ views.cams[0].axis < 0
    assert neighbours_of(back, views.cams, 2, 60.0).size == 0
    np.testing.assert_array_equal(neighbours_of(views.cams[2], views.cams, 2, 60.0)[:1], [2])


def test_guided_matches_follow_the_epipolar_geometry(views: Any) -> None:
    a, b = views.feats[1], views.feats[2]
    F = fundamental(views.cams[1], views.cams[2])
    m = guided_matches(a, b, F)
    ta, tb = views.truth[1][m[:, 0]], views.truth[2][m[:, 1]]
    assert len(m) > 1000
    assert np.mean((ta == tb) & (ta >= 0)) > 0.99
    wrong = guided_matches(a, b, fundamental(views.cams[1], views.cams[4]).T)
    assert len(wrong) < 0.1 * len(m)  # the wrong geometry admits few matches


def test_tracks_drop_photos_with_conflicting_keypoints() -> None:
    # photo 0 kp 0 - photo 1 kp 0 - photo 2 kp 0, and photo 2 kp 1 also matched to photo 1 kp 0
    pairs = np.array([[0, 1], [1, 2]])
    matches = [np.array([[0, 0]]), np.array([[0, 0], [0, 1]])]
    t = build_tracks([1, 1, 2], pairs, matches)
    assert t.track.tolist() == [0, 0] and t.image.tolist() == [0, 1] and t.kp.tolist() == [0, 0]
    empty = build_tracks([3, 3], np.array([[0, 1]]), [np.zeros((0, 2), np.int64)])
    assert empty.track.size == 0


def test_triangulated_points_are_accurate_and_tied_to_keypoints(views: Any) -> None:
    cloud = triangulate_map(views.cams, views.feats)
    assert len(cloud) > 2000
    first = np.searchsorted(cloud.obs_point, np.arange(len(cloud)))
    true = np.array(
        [
            views.truth[i][k]
            for i, k in zip(cloud.obs_image[first], cloud.obs_kp[first], strict=True)
        ]
    )
    assert np.mean(true < 0) < 0.01  # foreign keypoints rarely become points
    err = np.linalg.norm(cloud.xyz[true >= 0] - views.points[true[true >= 0]], axis=1)
    assert np.median(err) < 0.005 and np.percentile(err, 90) < 0.02
    # every observation is that photo's keypoint, within the reprojection bound
    for i, cam in enumerate(views.cams):
        sel = cloud.obs_image == i
        uv, z = project(cam, cloud.xyz[cloud.obs_point[sel]])
        px = np.linalg.norm(uv - views.feats[i].xy[cloud.obs_kp[sel]], axis=1)
        assert (z > 0).all() and px.max() <= TriangulationConfig().max_reproj_px + 1e-9
    assert (cloud.angle_deg >= 2.0).all()
    assert len(np.unique(np.c_[cloud.obs_point, cloud.obs_image], axis=0)) == len(cloud.obs_point)


def test_triangulation_config_is_validated() -> None:
    with pytest.raises(ValueError, match="ratio"):
        TriangulationConfig(ratio=1.5)
    with pytest.raises(ValueError, match="n_neighbours"):
        TriangulationConfig(n_neighbours=0)


def test_an_added_photo_extends_points_and_adds_new_ones(views: Any) -> None:
    base = [0, 1, 3, 4]
    full = triangulate_map([views.cams[i] for i in base], [views.feats[i] for i in base])
    # the map lacks the points of the world's second half: the new photo brings them
    keep = truth_of(full, [views.truth[i] for i in base]) < 1500
    new_id = np.cumsum(keep) - 1
    o = keep[full.obs_point]
    cloud = PointCloud(full.xyz[keep], new_id[full.obs_point[o]], full.obs_image[o],
                       full.obs_kp[o], full.reproj_px[keep], full.angle_deg[keep])  # fmt: skip

    def observed(n: int) -> tuple[np.ndarray, np.ndarray]:
        sel = cloud.obs_image == n
        return cloud.obs_kp[sel], cloud.obs_point[sel]

    added, nbrs = triangulate_added(
        views.cams[2],
        views.feats[2],
        [views.cams[i] for i in base],
        lambda n: views.feats[base[n]],
        observed,
        cloud.xyz,
    )
    assert sorted(base[int(n)] for n in nbrs) == [1, 3]
    # extended points: the new photo's keypoint is that point's own
    own = truth_of(cloud, [views.truth[i] for i in base])[added.attach_point]
    assert len(added.attach_point) > 300
    assert np.mean(views.truth[2][added.attach_kp] == own) > 0.99
    # new points are seen by the new photo and a neighbour, and are accurate
    new = added.cloud
    assert len(new) > 500 and set(np.unique(new.obs_image)) <= {0, 1, 2}
    first = np.searchsorted(new.obs_point, np.arange(len(new)))
    assert (new.obs_image[first] == 0).all()
    true = truth_of(new, [views.truth[i] for i in (2, 1, 3)])
    assert (true[true >= 0] >= 1500).mean() > 0.99  # the missing half, not duplicates
    err = np.linalg.norm(new.xyz[true >= 0] - views.points[true[true >= 0]], axis=1)
    assert np.median(err) < 0.01
