"""``--format rosbag``: a robot's recording into a MapSource (app.maps.importers.rosbag), with
its camera, its mounting, its sampling, and every way a bag can be wrong."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.bags.record import record_bag
from app.bags.tf import FORWARD_CAMERA, Rigid
from app.bags.track import Track, slerp
from app.errors import InvalidSource
from app.geo import GeoOrigin
from app.maps.importers import detect_format, load_source


def _bag(tmp_path: Path, rec: Any, storage: str = "mcap") -> Path:
    return record_bag(tmp_path / ("r.bag" if storage == "ros1" else "r"), rec, storage)


def _load(bag: Path, tmp_path: Path, **opts: Any) -> Any:
    opts.setdefault("image_topic", "/camera/image_raw/compressed")
    return load_source(bag, "rosbag", frames_dir=tmp_path / "frames", **opts)


def _same_rotation(q: np.ndarray, truth: np.ndarray) -> bool:
    return bool(min(np.abs(q - truth).max(), np.abs(q + truth).max()) < 1e-9)


@pytest.mark.parametrize("storage", ["ros1", "mcap"])
def test_cameras_from_odometry_and_tf_static(
    scene_recording: Any, tmp_path: Path, storage: str
) -> None:
    rec, truth = scene_recording(8, compressed=storage != "ros1")
    bag = _bag(tmp_path, rec, storage)
    assert detect_format(bag) == "rosbag"
    topic = "/camera/image_raw" if storage == "ros1" else "/camera/image_raw/compressed"
    src = _load(bag, tmp_path, image_topic=topic, odom_topic="/odom", every_m=0)
    assert len(src.images) == 8
    for im, p, q in zip(src.images, truth.positions, truth.orientations, strict=True):
        np.testing.assert_allclose(im.position, p, atol=1e-9)  # body pose + mounting = camera
        assert _same_rotation(im.orientation, q)
        np.testing.assert_allclose(im.intrinsics, truth.intrinsics)
        assert im.path.is_file()
    imp = src.meta["import"]
    assert imp["mounting"] == "/tf_static base_link -> camera_optical"
    assert imp["kept"] == 8 and imp["skipped"] == {} and imp["camera_info"] == "/camera/camera_info"
    assert "geo_origin" not in src.meta


def test_mounting_given_on_the_command_line(scene_recording: Any, tmp_path: Path) -> None:
    rec, truth = scene_recording(4, mounting=None)
    bag = _bag(tmp_path, rec)
    src = _load(bag, tmp_path, pose_topic="/odom", every_m=0)  # Odometry is a pose topic too
    assert all(im.orientation is None for im in src.images)  # no mounting known: positions only
    assert "positions only" in src.meta["import"]["mounting"]
    mount = Rigid.of([0.2, 0.0, 0.3], FORWARD_CAMERA)
    src = _load(bag, tmp_path, pose_topic="/odom", every_m=0, mounting=mount)
    for im, q in zip(src.images, truth.orientations, strict=True):
        assert _same_rotation(im.orientation, q)


def test_a_reference_every_d_metres(scene_recording: Any, tmp_path: Path) -> None:
    rec, truth = scene_recording(12)
    src = _load(_bag(tmp_path, rec), tmp_path, odom_topic="/odom", every_m=2.0)
    step = np.linalg.norm(np.diff(rec.positions, axis=0), axis=1)
    assert 1.0 < step.mean() < 2.0  # the scene's photos are ~1.2 m apart
    kept = [int(im.name[5:11]) for im in src.images]
    assert kept[0] == 1 and len(kept) < 12
    for a, b in zip(kept, kept[1:], strict=False):
        travelled = step[a - 1 : b - 1].sum()
        assert travelled >= 2.0 and travelled - step[b - 2] < 2.0  # the first frame past 2 m
    skipped = src.meta["import"]["skipped"]
    assert skipped == {"within 2 m of the last reference": 12 - len(kept)}


def test_frames_without_a_pose_are_counted(scene_recording: Any, tmp_path: Path) -> None:
    rec, truth = scene_recording(10)
    # the odometry stops after the 6th frame: the last 4 frames have none within 0.05 s
    rec = replace(rec, positions=rec.positions[:6], orientations=rec.orientations[:6],
                  odom_stamps=rec.stamps[:6])  # fmt: skip
    src = _load(_bag(tmp_path, rec), tmp_path, odom_topic="/odom", every_m=0, max_dt=0.05)
    assert len(src.images) == 6
    assert src.meta["import"]["skipped"] == {"no pose within 0.05 s": 4}
    assert src.meta["import"]["frames"] == 10
    for im, p in zip(src.images, truth.positions, strict=False):
        np.testing.assert_allclose(im.position, p, atol=1e-9)


def test_no_frame_with_a_pose_is_an_error(scene_recording: Any, tmp_path: Path) -> None:
    rec, _ = scene_recording(3)
    rec = replace(rec, odom_stamps=rec.stamps + 10**9)  # odometry a second after every frame
    with pytest.raises(
        InvalidSource, match=r"no frame .* could be used \(3 no pose within 0.1 s\)"
    ):
        _load(_bag(tmp_path, rec), tmp_path, odom_topic="/odom")


def test_interpolation_between_poses() -> None:
    q0 = np.array([1.0, 0, 0, 0])
    q1 = np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])  # 90 degrees about z
    tr = Track.of([(0, np.zeros(3), q0), (100, np.array([1.0, 2.0, 0.0]), q1)], 1e-6 * 100)
    p, q, why = tr.at(25)
    assert why is None
    np.testing.assert_allclose(p, [0.25, 0.5, 0.0])
    np.testing.assert_allclose(q, [np.cos(np.pi / 16), 0, 0, np.sin(np.pi / 16)], atol=1e-12)
    np.testing.assert_allclose(slerp(q0, -q1, 0.5), slerp(q0, q1, 0.5), atol=1e-12)


def test_gps_positions_in_enu_and_the_bad_fixes(scene_recording: Any, tmp_path: Path) -> None:
    origin = GeoOrigin(-27.4775, 153.0280, 25.0)
    rec, truth = scene_recording(8)
    fixes = np.array([origin.to_geodetic(p) for p in truth.positions])
    status = np.zeros(8, np.int64)
    status[2] = -1  # NO_FIX
    fixes[5, 0] = np.nan  # a NaN fix
    rec = replace(rec, fixes=fixes, fix_status=status)
    bag = _bag(tmp_path, rec)
    src = _load(bag, tmp_path, gps_topic="/gps/fix", every_m=0, origin=origin)
    assert src.meta["geo_origin"] == origin.to_meta()
    left_out = src.meta["import"]["fixes_left_out"]
    assert left_out == {
        "no fix (status NO_FIX)": 1,
        "a fix that is not a number (NaN latitude or longitude)": 1,
    }
    # the frames at the two bad fixes have no fix within 0.1 s: interpolated between neighbours
    # 0.2 s apart (within 2 max_dt), so every frame is kept, at the truth's position to a mm
    assert len(src.images) == 8
    for i, (im, p) in enumerate(zip(src.images, truth.positions, strict=True)):
        tol = 1e-6 if i not in (2, 5) else 0.1  # the scene's path curves a little between
        np.testing.assert_allclose(im.position, p, atol=tol)
        assert im.orientation is None
    # no origin given: the first fix is the origin
    src = _load(bag, tmp_path, gps_topic="/gps/fix", every_m=0)
    np.testing.assert_allclose(src.images[0].position, 0.0, atol=1e-6)


def test_gps_without_any_fix_is_refused(scene_recording: Any, tmp_path: Path) -> None:
    rec, _ = scene_recording(3)
    rec = replace(rec, fixes=np.full((3, 3), np.nan))
    with pytest.raises(InvalidSource, match=r"no usable GNSS fix \(3 a fix that is not a number"):
        _load(_bag(tmp_path, rec), tmp_path, gps_topic="/gps/fix")


def test_wrong_topics_are_named(scene_recording: Any, tmp_path: Path) -> None:
    rec, _ = scene_recording(2)
    bag = _bag(tmp_path, rec)
    with pytest.raises(
        InvalidSource,
        match="topic '/camera/camera_info' is sensor_msgs/msg/CameraInfo, the odometry",
    ):
        _load(bag, tmp_path, odom_topic="/camera/camera_info")
    with pytest.raises(
        InvalidSource, match="topic '/odom' is nav_msgs/msg/Odometry, the camera must be"
    ):
        _load(bag, tmp_path, image_topic="/odom", odom_topic="/odom")
    with pytest.raises(InvalidSource, match="no topic '/front/image' for the camera"):
        _load(bag, tmp_path, image_topic="/front/image", odom_topic="/odom")
    with pytest.raises(InvalidSource, match="one source of positions"):
        _load(bag, tmp_path)
    with pytest.raises(InvalidSource, match="one source of positions"):
        _load(bag, tmp_path, odom_topic="/odom", gps_topic="/gps/fix")
    with pytest.raises(ValueError, match="does not take"):
        load_source(bag, "csv", image_topic="/x")


def test_unknown_compressed_format_names_the_frame(scene_recording: Any, tmp_path: Path) -> None:
    bogus = tmp_path / "f.jpg"
    rec, _ = scene_recording(2)
    bogus.write_bytes(b"GIF89a" + rec.photos[0].read_bytes()[3:])  # neither JPEG nor PNG
    rec = replace(rec, photos=[rec.photos[0], bogus])
    with pytest.raises(
        InvalidSource, match="frame 2: compressed image of format 'jpeg' is neither"
    ):
        _load(_bag(tmp_path, rec), tmp_path, odom_topic="/odom", every_m=0)
