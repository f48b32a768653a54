"""The pose step of localize on the small scene: odd photos against a map of the even ones."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.localize import localize
from app.localize.pose.camera import check_intrinsics, query_camera, shared_camera, to_working_size
from app.localize.pose.estimate import PoseConfig
from app.maps.build import build_map
from app.maps.cameras import camera_of
from app.maps.importers import load_source
from app.maps.model import MapSource
from app.maps.store import open_map
from app.rotations import rotation_angle_deg

QUERIES = (5, 13, 21, 29, 37)  # odd photos of round 1


@pytest.fixture(scope="module")
def scene(small_scene_dir: Path) -> dict[int, object]:
    return {im.sequence: im for im in load_source(small_scene_dir).images}


def _gray(im: object) -> np.ndarray:
    gray = cv2.imread(str(im.path), cv2.IMREAD_GRAYSCALE)  # type: ignore[attr-defined]
    assert gray is not None
    return gray


def test_odd_photos_get_their_pose(small_even_map_dir: Path, scene: dict) -> None:
    m = open_map(small_even_map_dir)
    pos, rot = [], []
    for seq in QUERIES:
        im = scene[seq]
        r = localize(m, _gray(im), intrinsics=im.intrinsics)
        assert r.localized and r.pose is not None, r.pose_reason
        assert r.pose_reason is None and r.pose.method == "pnp"
        assert r.pose.inliers >= 30 and 0 < r.pose.reprojection_px < 2.0
        cam = camera_of(im.intrinsics, im.orientation, im.position)
        pos.append(np.linalg.norm(r.pose.position - cam.C))
        rot.append(rotation_angle_deg(r.pose.R, cam.R))
        np.testing.assert_allclose(np.linalg.norm(r.pose.orientation), 1.0)
        assert r.timings.pose_ms > 0
        # matches observing pose points carry PnP inliers; the best references most of them
        assert all(mm.inliers is not None for mm in r.matches)
        assert max(mm.inliers for mm in r.matches[:2]) >= 0.5 * r.pose.inliers
    # 320x240: one pixel is ~16 cm of facade at 45 m
    assert np.median(pos) < 0.15 and max(pos) < 0.4 and max(rot) < 0.5


def test_the_map_camera_is_used_and_scaled(small_even_map_dir: Path, scene: dict) -> None:
    m = open_map(small_even_map_dir)
    shared = shared_camera(m)
    assert shared is not None and shared[1] == (320, 240)
    im = scene[21]
    cam = camera_of(im.intrinsics, im.orientation, im.position)
    big = cv2.resize(_gray(im), (640, 480), interpolation=cv2.INTER_LINEAR)
    r = localize(m, big)  # no intrinsics: the map's, scaled by 2
    assert r.pose is not None, r.pose_reason
    assert np.linalg.norm(r.pose.position - cam.C) < 0.4
    wide = cv2.resize(_gray(im), (400, 240))
    r = localize(m, wide)
    assert r.pose is None and "aspect ratio" in (r.pose_reason or "")
    assert r.localized  # retrieval still answers


def test_the_map_camera_is_the_one_most_references_share(
    small_even_map_dir: Path, small_scene_dir: Path, scene: dict, tmp_path: Path
) -> None:
    """A reference added without a camera (or with another one) leaves the map its camera:
    queries without intrinsics keep their pose. Two cameras in equal shares are none."""
    import shutil

    from app.maps.writer import MapWriter

    shutil.copytree(small_even_map_dir, tmp_path / "map")
    writer = MapWriter(tmp_path / "map")
    before = shared_camera(writer.snapshot)
    assert before is not None
    writer.add(scene[7].path, scene[7].position, name="no-camera.png")
    k_phone = np.array([250.0, 250.0, 160.0, 120.0])
    writer.add(scene[9].path, scene[9].position, intrinsics=k_phone, name="phone.png")
    grown = writer.snapshot
    after = shared_camera(grown)
    assert after is not None and after[1] == before[1]
    np.testing.assert_array_equal(after[0], before[0])
    im = scene[21]
    r = localize(grown, _gray(im))  # no intrinsics: the map's camera still
    assert r.pose is not None, r.pose_reason
    assert (
        np.linalg.norm(r.pose.position - camera_of(im.intrinsics, im.orientation, im.position).C)
        < 0.4
    )

    src = load_source(small_scene_dir).images[:4]
    k_other = np.asarray(src[0].intrinsics) * [1.5, 1.5, 1, 1]
    halves = tuple(
        replace(im, orientation=None, intrinsics=k_other if n % 2 else im.intrinsics)
        for n, im in enumerate(src)
    )
    m = build_map(MapSource(images=halves, name="halves"), tmp_path / "halves", workers=1)
    assert shared_camera(m) is None  # no camera is most references'
    k, reason = query_camera(m, (320, 240), None, shared_camera(m))
    assert k is None and "no camera is shared by most" in (reason or "")


def test_refusals_and_maps_without_points(small_scene_dir: Path, tmp_path: Path) -> None:
    src = load_source(small_scene_dir)
    plain = tuple(replace(im, orientation=None, intrinsics=None) for im in src.images[:8])
    m = build_map(MapSource(images=plain, name="plain"), tmp_path / "plain", workers=1)
    assert len(m.pose_points) == 0
    r = localize(m, _gray(src.images[3]), k=3, intrinsics=src.images[3].intrinsics)
    assert r.localized and r.pose is None and "no 3D points" in (r.pose_reason or "")
    # no 3D points: the references are verified by two-view geometry instead
    assert all(mm.inliers is not None for mm in r.matches)
    assert r.matches[0].inliers > 20
    r = localize(m, _gray(src.images[3]), backend="emd")
    assert r.pose is None and "backend surf" in (r.pose_reason or "")
    noise = np.random.default_rng(0).integers(0, 255, (240, 320), dtype=np.uint8)
    r = localize(m, noise)
    assert not r.localized and r.pose is None
    assert (r.pose_reason or "").startswith("not localized")


def test_rerank_orders_by_inliers(small_even_map_dir: Path, scene: dict) -> None:
    m = open_map(small_even_map_dir)
    im = scene[13]
    plain = localize(m, _gray(im), k=6, intrinsics=im.intrinsics)
    ranked = localize(m, _gray(im), k=6, intrinsics=im.intrinsics, rerank=True)
    counts = [mm.inliers for mm in ranked.matches]
    assert counts == sorted(counts, reverse=True)
    assert [mm.rank for mm in ranked.matches] == list(range(1, 7))
    assert {mm.image_id for mm in ranked.matches} == {mm.image_id for mm in plain.matches}
    np.testing.assert_allclose(ranked.pose.position, plain.pose.position)  # type: ignore[union-attr]


def test_intrinsics_are_checked_and_carried_to_the_working_size() -> None:
    assert check_intrinsics((None, None, None, None)) is None
    np.testing.assert_array_equal(
        check_intrinsics((500, 500, 319.5, 239.5)), [500, 500, 319.5, 239.5]
    )
    with pytest.raises(ValueError, match="missing cy"):
        check_intrinsics((500, 500, 319.5, None))
    with pytest.raises(ValueError, match="finite"):
        check_intrinsics((500, 500, float("nan"), 239.5))
    with pytest.raises(ValueError, match="> 0"):
        check_intrinsics((-500, 500, 319.5, 239.5))
    k = np.array([1000.0, 1000.0, 1535.5, 1023.5])  # a 3072x2048 upload worked on at 1536x1024
    np.testing.assert_allclose(
        to_working_size(k, (3072, 2048), (1536, 1024)), [500, 500, 767.5, 511.5]
    )
    assert to_working_size(k, (3072, 2048), (3072, 2048)) is not k


def test_query_camera_without_a_shared_one() -> None:
    K, why = query_camera(None, (640, 480), None, None)  # type: ignore[arg-type]
    assert K is None and "fx, fy, cx, cy" in (why or "")
    K, why = query_camera(None, (640, 480), np.array([500.0, 501, 320, 240]), None)  # type: ignore[arg-type]
    assert why is None and K[1, 1] == 501 and K[0, 2] == 320


def test_pose_config_is_validated() -> None:
    with pytest.raises(ValueError, match="min_inliers"):
        PoseConfig(min_inliers=3)
    with pytest.raises(ValueError, match="retry_references"):
        PoseConfig(references=3, retry_references=2)
