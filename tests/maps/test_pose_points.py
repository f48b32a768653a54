"""Pose points of a map: triangulated at build, kept through adds, compactions and reloads."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from app.errors import MapError
from app.maps.cameras import project
from app.maps.default import is_current
from app.maps.generation import MANIFEST, POSE_ARRAYS, VERSION
from app.maps.pose_build import row_camera
from app.maps.pose_points import added_path, mean_descriptors
from app.maps.store import open_map
from app.maps.writer import MapWriter
from tests.maps.conftest import as_version


def _check_points(m, mean: bool = True) -> None:
    """Every observation is the observing photo's keypoint, within 1.5 px of the point's
    projection, and (``mean``) every point's descriptor is the mean of its observations'."""
    pp = m.pose_points
    assert len(pp) > 0
    assert np.all(np.diff(pp.obs_image) >= 0)  # sorted by image id
    desc = np.zeros((len(pp.obs_point), m.dim), np.float32)
    for image_id in np.unique(pp.obs_image):
        f = m.image_features(int(image_id))
        kp, pt = pp.observations_of(int(image_id))
        assert len(np.unique(pt)) == len(pt) and kp.max() < len(f.xy)
        uv, z = project(row_camera(m._rows[int(image_id)]), pp.xyz[pt])
        assert (z > 0).all()
        assert np.linalg.norm(uv - f.xy[kp], axis=1).max() < 1.5 + 1e-6
        lo = np.searchsorted(pp.obs_image, image_id)
        desc[lo : lo + len(kp)] = f.descriptors[kp]
    if mean:
        want = mean_descriptors(pp.obs_point, desc, len(pp))
        np.testing.assert_allclose(pp.descriptors, want, atol=2e-3)


def test_a_map_of_full_cameras_has_pose_points(small_map: Path) -> None:
    m = open_map(small_map)
    assert m.manifest["version"] == VERSION
    assert all(f"{m._base.name}/{n}.npy" in m.manifest["files"] for n in POSE_ARRAYS)
    _check_points(m)
    counts = m.pose_points.observed_count()
    assert len(counts) == len(m.image_ids) and counts[:, 1].min() >= 20
    # the imported (exported) points stay what ICP-BP uses
    assert m.points3d is not None and len(m.points3d) != len(m.pose_points)
    again = open_map(small_map)
    np.testing.assert_array_equal(again.pose_points.xyz, m.pose_points.xyz)
    assert m.info()["pose_points"] == len(m.pose_points)


def test_an_altered_pose_array_is_refused(map_copy: Path) -> None:
    m = open_map(map_copy)
    path = map_copy / m._base.name / "pose_points3d.npy"
    data = bytearray(path.read_bytes())
    data[-3] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(MapError, match="pose_points3d"):
        open_map(map_copy)


def test_a_version_1_map_still_opens_without_pose_points(map_copy: Path) -> None:
    m = open_map(map_copy)
    as_version(map_copy, 1)
    manifest = json.loads((map_copy / MANIFEST).read_text())
    manifest["meta"]["recipe_digest"] = "d1"
    (map_copy / MANIFEST).write_text(json.dumps(manifest))
    old = open_map(map_copy)
    assert len(old.pose_points) == 0 and len(old.image_ids) == len(m.image_ids)
    assert not is_current(map_copy, "d1")  # a default map this old is built again
    manifest["version"] = VERSION - 1
    (map_copy / MANIFEST).write_text(json.dumps(manifest))
    assert not is_current(map_copy, "d1")  # nor one without the whole-image descriptors
    manifest["version"] = VERSION
    (map_copy / MANIFEST).write_text(json.dumps(manifest))
    assert is_current(map_copy, "d1") and not is_current(map_copy, "d2")
    manifest["version"] = VERSION + 1
    (map_copy / MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(MapError, match=f"version {VERSION + 1}"):
        open_map(map_copy)


def test_remove_and_add_with_a_camera_keep_the_points(map_copy: Path) -> None:
    writer = MapWriter(map_copy)
    m0 = writer.snapshot
    victim = int(m0.image_ids[20])
    row = m0._rows[victim]
    seen_before = len(m0.pose_points.observations_of(victim)[1])
    image = map_copy / row.image_file
    data = image.read_bytes()
    m1 = writer.remove(victim)  # a flat index: compacted at once
    assert m1.pose_base_count == len(m1.pose_points) > 0
    assert len(m1.pose_points.observations_of(victim)[1]) == 0
    assert len(m1.pose_points) <= len(m0.pose_points)
    k = np.array([row.fx, row.fy, row.cx, row.cy])
    q = np.array([row.qw, row.qx, row.qy, row.qz])
    m2 = writer.add(data, (row.x, row.y, row.z), orientation=q, intrinsics=k, name="back.png")
    new_id = int(m2.image_ids[~np.isin(m2.image_ids, m1.image_ids)][0])
    assert added_path(map_copy, new_id).is_file()
    kp, pt = m2.pose_points.observations_of(new_id)
    assert len(pt) > 0.5 * seen_before  # it sees the points around it again
    assert len(m2.pose_points) >= len(m1.pose_points)
    _check_points(m2, mean=False)  # extended points keep their descriptor until compaction
    reloaded = open_map(map_copy)
    np.testing.assert_array_equal(reloaded.pose_points.obs_point, m2.pose_points.obs_point)
    np.testing.assert_array_equal(reloaded.pose_points.xyz, m2.pose_points.xyz)
    m3 = writer.compact()
    assert m3.pose_base_count == len(m3.pose_points) == len(m2.pose_points)
    assert not added_path(map_copy, new_id).exists()
    np.testing.assert_array_equal(m3.pose_points.xyz, m2.pose_points.xyz)
    np.testing.assert_array_equal(m3.pose_points.observations_of(new_id)[0], kp)
    _check_points(open_map(map_copy))


def test_an_add_without_a_camera_has_no_points_of_its_own(map_copy: Path) -> None:
    writer = MapWriter(map_copy)
    m0 = writer.snapshot
    data = (map_copy / m0._rows[int(m0.image_ids[5])].image_file).read_bytes()
    m1 = writer.add(data, (0.0, 0.0, 1.6), name="plain.png")
    new_id = int(m1.image_ids[~np.isin(m1.image_ids, m0.image_ids)][0])
    assert len(m1.pose_points.observations_of(new_id)[1]) == 0
    np.testing.assert_array_equal(m1.pose_points.xyz, m0.pose_points.xyz)


def test_rebuild_triangulates_again(map_copy: Path) -> None:
    from dataclasses import replace

    writer = MapWriter(map_copy)
    before = writer.snapshot
    after = writer.rebuild(replace(before.extract_config, max_keypoints=150), workers=1)
    assert after.pose_base_count == len(after.pose_points) > 0
    assert max(after.image(int(i)).n_keypoints for i in after.image_ids) <= 150
    assert len(after.pose_points) < len(before.pose_points)
    _check_points(after)
