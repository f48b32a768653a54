"""``map build BAG --format rosbag ...``: a map from a robot's recording, and the one-line
errors (exit 2) of a bag that cannot be used, with nothing left behind."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.bags.record import record_bag
from app.cli import main
from app.maps.store import open_map

FAST = ["--workers", "1", "--quiet", "--max-keypoints", "300"]


def test_build_from_a_ros1_bag(
    scene_recording: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rec, truth = scene_recording(8, compressed=False)
    bag = record_bag(tmp_path / "run.bag", rec, "ros1")
    out = tmp_path / "map"
    argv = ["map", "build", str(bag), "--format", "rosbag", "--image-topic", "/camera/image_raw",
            "--odom-topic", "/odom", "--every-m", "0", "--out", str(out), *FAST]  # fmt: skip
    assert main(argv) == 0
    printed = capsys.readouterr().out
    head, _, tail = printed.partition("}\n{")
    imp = json.loads(head + "}")["import"]
    assert imp["kept"] == 8 and imp["mounting"] == "/tf_static base_link -> camera_optical"
    assert json.loads("{" + tail)["images"] == 8
    snap = open_map(out)
    assert len(snap.pose_points) > 0  # full cameras: the map triangulated its points
    for image_id, p in zip(snap.image_ids, truth.positions, strict=True):
        np.testing.assert_allclose(snap.image(int(image_id)).position, p, atol=1e-9)
    assert not list(tmp_path.glob(".map.frames-*"))  # the frames folder is gone, the map kept them
    assert sorted(p.name for p in (out / "images").iterdir()) == [
        f"frame{n:06d}.png" for n in range(1, 9)
    ]


def _fails(argv: list[str], capsys: pytest.CaptureFixture[str], message: str) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err and "Traceback" not in err


def test_bad_bags_are_one_line_errors(
    scene_recording: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rec, _ = scene_recording(4)
    bag = record_bag(tmp_path / "run", rec, "mcap")
    out = tmp_path / "map"
    base = ["map", "build", str(bag), "--out", str(out), *FAST]
    image = ["--image-topic", "/camera/image_raw/compressed"]
    _fails(
        [*base, *image, "--odom-topic", "/camera/camera_info"],
        capsys,
        "is sensor_msgs/msg/CameraInfo",
    )
    _fails([*base, *image, "--odom-topic", "/wheels"], capsys, "no topic '/wheels'")
    _fails([*base, "--odom-topic", "/odom"], capsys, "needs --image-topic")
    zeros = ["0"] * 7
    _fails([*base, *image, "--odom-topic", "/odom", "--mounting", *zeros], capsys, "quaternion")
    _fails([*base, *image, "--gps-topic", "/gps/fix"], capsys, "no topic '/gps/fix'")
    (mcap,) = bag.glob("*.mcap")
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 3])  # a recording cut short
    _fails([*base, *image, "--odom-topic", "/odom"], capsys, "cut short or damaged")
    assert not out.exists() and not list(tmp_path.glob(".map*"))  # nothing half-built


def test_bag_flags_need_a_bag(
    small_scene_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = [
        "map",
        "build",
        str(small_scene_dir),
        "--out",
        str(tmp_path / "m"),
        "--image-topic",
        "/c",
    ]
    _fails(argv, capsys, "--image-topic apply to --format rosbag only")
    _fails([*argv[:5], "--origin", "91,0"], capsys, "latitude")
