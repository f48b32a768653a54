"""2D-3D matching, PnP and the refusal checks on seeded synthetic views; two-view inliers."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from app.localize.pose.pnp import camera_pose, match_points, refusal, solve_pnp
from app.localize.verify import fundamental_inliers, tentative_matches
from app.maps.pose_points import mean_descriptors
from app.maps.triangulate import triangulate_map
from app.rotations import rotation_angle_deg

REFUSAL = {"min_inliers": 30, "min_inlier_ratio": 0.1, "min_spread": 0.03, "min_3d_spread": 0.05}


@pytest.fixture(scope="module")
def cloud_and_desc(views: Any) -> tuple[Any, np.ndarray]:
    """Points triangulated from views 0, 1, 3, 4 (2 is held out) and their mean descriptors."""
    base = [0, 1, 3, 4]
    cloud = triangulate_map([views.cams[i] for i in base], [views.feats[i] for i in base])
    offset = np.cumsum([0] + [len(views.feats[i].xy) for i in base])
    desc = np.concatenate([views.feats[i].descriptors for i in base])
    obs_desc = desc[offset[cloud.obs_image] + cloud.obs_kp]
    return cloud, mean_descriptors(cloud.obs_point, obs_desc, len(cloud))


def test_match_points_ratio_and_one_to_one() -> None:
    pts = np.eye(4, dtype=np.float32)
    q = np.array([[1, 0, 0, 0], [0.9, 0.1, 0, 0], [0.6, 0.55, 0, 0], [0, 0, 0, 1]], np.float32)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    qi, pi = match_points(q, pts, ratio=0.8)
    # row 2 is ambiguous (ratio test), rows 0 and 1 want point 0: the closer (row 0) keeps it
    assert sorted(zip(qi.tolist(), pi.tolist(), strict=True)) == [(0, 0), (3, 3)]
    assert match_points(q[:0], pts, 0.8)[0].size == 0


def test_a_held_out_camera_is_recovered(views: Any, cloud_and_desc: Any, make_view: Any) -> None:
    cloud, desc = cloud_and_desc
    kp, _ = make_view(views.cams[2])
    qi, pi = match_points(kp.descriptors, desc, ratio=0.85)
    solved = solve_pnp(cloud.xyz[pi], kp.xy[qi].astype(np.float64), views.K, 4.0, 1000, 0.9999,
                       2.0)  # fmt: skip
    assert solved is not None
    rvec, tvec, mask = solved
    R, C = camera_pose(rvec, tvec)
    assert np.linalg.norm(C - views.cams[2].C) < 0.005
    assert rotation_angle_deg(R, views.cams[2].R) < 0.02
    assert mask.sum() > 1000
    centres = np.stack([c.C for c in views.cams])
    X, x = cloud.xyz[pi][mask], kp.xy[qi][mask]
    assert refusal(C, x, X, len(qi), views.size, centres, 3.0, **REFUSAL) is None
    # the same pose, refused by each check in turn
    few = refusal(C, x[:20], X[:20], 20, views.size, centres, 3.0, **REFUSAL)
    assert few is not None and "too few PnP inliers" in few
    share = refusal(C, x[:40], X[:40], 1000, views.size, centres, 3.0, **REFUSAL)
    assert share is not None and "share" in share
    window = np.flatnonzero(np.linalg.norm(x - x[0], axis=1) < 25)[:40]
    bunched = refusal(C, x[window], X[window], len(window), views.size, centres, 3.0,
                      **{**REFUSAL, "min_inliers": 6})  # fmt: skip
    assert bunched is not None and "bunched" in bunched
    line = np.c_[np.linspace(-1, 1, 50), np.full(50, 10.0), np.linspace(0, 2, 50)]
    spread = np.random.default_rng(0).uniform([0, 0], [1535, 1023], (50, 2))
    collinear = refusal(C, spread, line, 50, views.size, centres, 3.0, **REFUSAL)
    assert collinear is not None and "line" in collinear
    far = refusal(C + 10.0, x, X, len(qi), views.size, centres, 3.0, **REFUSAL)
    assert far is not None and "outside the mapped area" in far


def test_a_photo_of_something_else_gets_no_pose(
    views: Any, cloud_and_desc: Any, make_view: Any
) -> None:
    cloud, desc = cloud_and_desc
    kp, truth = make_view(views.cams[2], n_foreign=3000)
    foreign = truth < 0
    qi, pi = match_points(kp.descriptors[foreign], desc, ratio=0.85)
    centres = np.stack([c.C for c in views.cams])
    solved = solve_pnp(cloud.xyz[pi], kp.xy[foreign][qi].astype(np.float64), views.K, 4.0, 1000,
                       0.9999, 2.0)  # fmt: skip
    if solved is not None:  # RANSAC may fit a minimal sample; the checks refuse it
        rvec, tvec, mask = solved
        _, C = camera_pose(rvec, tvec)
        x, X = kp.xy[foreign][qi][mask], cloud.xyz[pi][mask]
        assert refusal(C, x, X, len(qi), views.size, centres, 3.0, **REFUSAL) is not None


def test_fundamental_inliers_separate_genuine_from_random(views: Any) -> None:
    a, b = views.feats[1], views.feats[3]
    xa, xb = tentative_matches(a.xy, a.descriptors, b.xy, b.descriptors, 0.8)
    assert len(xa) > 1000
    genuine = fundamental_inliers(xa, xb, 1.5)
    rng = np.random.default_rng(3)
    shuffled = fundamental_inliers(xa, xb[rng.permutation(len(xb))], 1.5)
    assert genuine > 0.9 * len(xa) and shuffled < 0.1 * len(xa)
    assert fundamental_inliers(xa[:5], xb[:5], 1.5) == 0
