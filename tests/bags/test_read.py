"""Bags recorded with rosbags' writers and read back (app.bags): every storage, the messages'
conventions, and the damage and mistakes a reader must name."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from app.bags.messages import fix_of, frame_file, intrinsics_of, pose_of, raw_pixels, transforms_of
from app.bags.read import Bag
from app.bags.record import record_bag
from app.bags.tf import FORWARD_CAMERA, Rigid, StaticTree, parse_mounting
from app.errors import InvalidSource


def bag_path(tmp_path: Path, storage: str) -> Path:
    return tmp_path / ("run.bag" if storage == "ros1" else f"run-{storage}")


@pytest.mark.parametrize(
    ("storage", "compressed"), [("ros1", False), ("sqlite3", True), ("mcap", True), ("mcap", False)]
)
def test_every_storage_reads_back(
    scene_recording: Any, tmp_path: Path, storage: str, compressed: bool
) -> None:
    fixes = np.array([[-27.47, 153.02, 20.0]] * 4)
    rec, truth = scene_recording(4, compressed=compressed, fixes=fixes)
    out = record_bag(bag_path(tmp_path, storage), rec, storage)
    image_topic = "/camera/image_raw/compressed" if compressed else "/camera/image_raw"
    with Bag(out) as bag:
        assert bag.counts[image_topic] == 4 and bag.counts["/odom"] == 4
        assert bag.topics["/camera/camera_info"] == "sensor_msgs/msg/CameraInfo"
        stamps = [t for t, _ in bag.read(image_topic)]
        assert stamps == rec.stamps.tolist()  # the header's stamps
        for (_, msg), photo in zip(bag.read(image_topic), rec.photos, strict=True):
            data, suffix = frame_file(msg)
            if compressed:
                assert data == photo.read_bytes()  # the recorded file, unchanged
            else:
                assert suffix == ".png"
                got = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
                np.testing.assert_array_equal(got, cv2.imread(str(photo), cv2.IMREAD_COLOR))
        (_, odom), *_ = bag.read("/odom")
        p, q = pose_of(odom)
        np.testing.assert_allclose(p, rec.positions[0])
        np.testing.assert_allclose(q, rec.orientations[0], atol=1e-12)
        (_, info), *_ = bag.read("/camera/camera_info")
        np.testing.assert_allclose(intrinsics_of(info).k, truth.intrinsics)
        (_, tf), *_ = bag.read("/tf_static")
        ((parent, child, t, qm),) = transforms_of(tf)
        assert (parent, child) == ("base_link", "camera_optical")
        np.testing.assert_allclose(t, [0.2, 0.0, 0.3])
        np.testing.assert_allclose(qm, FORWARD_CAMERA, atol=1e-12)
        (_, fix), *_ = bag.read("/gps/fix")
        assert fix_of(fix).problem is None and fix_of(fix).lat == -27.47


def test_missing_topic_and_wrong_type_are_named(scene_recording: Any, tmp_path: Path) -> None:
    rec, _ = scene_recording(2)
    out = record_bag(bag_path(tmp_path, "mcap"), rec, "mcap")
    with Bag(out) as bag:
        with pytest.raises(
            InvalidSource,
            match=r"no topic '/cam' .* the bag has: .*/odom \(nav_msgs/msg/Odometry\)",
        ):
            bag.require("/cam", ("sensor_msgs/msg/Image",), "camera")
        with pytest.raises(InvalidSource, match="is nav_msgs/msg/Odometry, the camera must be"):
            bag.require("/odom", ("sensor_msgs/msg/Image",), "camera")


@pytest.mark.parametrize("storage", ["ros1", "sqlite3", "mcap"])
def test_truncated_bag_is_a_clear_error(scene_recording: Any, tmp_path: Path, storage: str) -> None:
    rec, _ = scene_recording(6, compressed=storage != "ros1")
    out = record_bag(bag_path(tmp_path, storage), rec, storage)
    files = [out] if out.is_file() else [p for p in out.iterdir() if p.name != "metadata.yaml"]
    for f in files:
        data = f.read_bytes()
        f.write_bytes(data[: len(data) // 2])
    topic = "/camera/image_raw" if storage == "ros1" else "/camera/image_raw/compressed"
    with pytest.raises(InvalidSource, match="cut short or damaged"):
        with Bag(out) as bag:
            for _ in bag.read(topic):
                pass


def test_not_a_bag(tmp_path: Path) -> None:
    with pytest.raises(InvalidSource, match="no such bag"):
        Bag(tmp_path / "none.bag").__enter__()
    (tmp_path / "folder").mkdir()
    with pytest.raises(InvalidSource, match="metadata.yaml"):
        Bag(tmp_path / "folder").__enter__()
    (tmp_path / "x.txt").write_text("hello")
    with pytest.raises(InvalidSource, match="ROS 1 .bag file"):
        Bag(tmp_path / "x.txt").__enter__()
    (tmp_path / "x.bag").write_bytes(b"#ROSBAG V2.0\n" + b"\0" * 20)
    with pytest.raises(InvalidSource, match="cannot read the bag"):
        Bag(tmp_path / "x.bag").__enter__()


def _image(encoding: str, data: np.ndarray, h: int, w: int, step: int) -> Any:
    from rosbags.typesys import Stores, get_typestore

    t = get_typestore(Stores.ROS2_HUMBLE).types
    header = t["std_msgs/msg/Header"](
        stamp=t["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="c"
    )
    return t["sensor_msgs/msg/Image"](
        header=header, height=h, width=w, encoding=encoding, is_bigendian=0, step=step,
        data=np.ascontiguousarray(data).reshape(-1).view(np.uint8),
    )  # fmt: skip


def test_raw_encodings() -> None:
    rng = np.random.default_rng(0)
    bgr = rng.integers(0, 256, (4, 6, 3), np.uint8)
    np.testing.assert_array_equal(raw_pixels(_image("bgr8", bgr, 4, 6, 18)), bgr)
    rgb = raw_pixels(_image("rgb8", bgr[:, :, ::-1], 4, 6, 18))
    np.testing.assert_array_equal(rgb, bgr)  # converted to BGR
    mono16 = (rng.integers(0, 65536, (4, 6))).astype(np.uint16)
    got = raw_pixels(_image("mono16", mono16, 4, 6, 12))
    assert got.dtype == np.uint8 and got.shape == (4, 6)
    assert np.abs(got.astype(int) - mono16 // 257).max() <= 1
    with pytest.raises(InvalidSource, match="unknown or unreadable image encoding 'weird42'"):
        raw_pixels(_image("weird42", bgr, 4, 6, 18))
    with pytest.raises(InvalidSource, match="no pixels"):
        raw_pixels(_image("bgr8", bgr[:0], 0, 6, 18))


def test_fixes_say_why_they_cannot_be_used() -> None:
    from types import SimpleNamespace as N

    def fix(status: int, lat: float, lon: float, alt: float = 1.0) -> Any:
        return N(status=N(status=status), latitude=lat, longitude=lon, altitude=alt)

    assert fix_of(fix(0, 1.0, 2.0)).problem is None
    assert "NO_FIX" in (fix_of(fix(-1, 1.0, 2.0)).problem or "")
    assert "not a number" in (fix_of(fix(0, float("nan"), 2.0)).problem or "")
    assert "outside the globe" in (fix_of(fix(0, 95.0, 2.0)).problem or "")
    assert np.isnan(fix_of(fix(0, 1.0, 2.0, float("nan"))).alt)  # a 2-D fix


def test_static_tree_chains_and_names_what_is_missing() -> None:
    tree = StaticTree(
        [
            ("base_link", "mast", np.array([0.0, 0.0, 1.0]), np.array([1.0, 0, 0, 0])),
            ("mast", "camera_optical", np.array([0.1, 0.0, 0.0]), np.array(FORWARD_CAMERA)),
        ]
    )
    T = tree.lookup("base_link", "camera_optical")
    np.testing.assert_allclose(T.t, [0.1, 0.0, 1.0])
    np.testing.assert_allclose(T.R @ [0, 0, 1.0], [1.0, 0, 0], atol=1e-12)  # optical z = forward
    back = tree.lookup("camera_optical", "base_link")
    np.testing.assert_allclose((back @ T).R, np.eye(3), atol=1e-12)
    with pytest.raises(
        InvalidSource, match="no static transform joins frame 'base_link' to 'lidar'"
    ):
        tree.lookup("base_link", "lidar")
    m = parse_mounting([0.2, 0, 0.3, *FORWARD_CAMERA])
    assert isinstance(m, Rigid) and np.allclose(m.t, [0.2, 0, 0.3])
    for bad in ([1, 2, 3], [0, 0, 0, 0, 0, 0, 0], [0, 0, float("nan"), 1, 0, 0, 0]):
        with pytest.raises(ValueError):
            parse_mounting(bad)
