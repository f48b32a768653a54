"""``client replay-bag``: a bag's frames sent to a real server as one session, the answers
written as a ROS 2 MCAP bag, read back with rosbags' AnyReader, equal to the HTTP answers."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.bags.record import record_bag
from app.cli import main
from app.client.replay_bag import PLACE_SIGMA_M, POSE_SIGMA_M, answer_poses


def _read(out: Path) -> dict[str, list[tuple[int, Any]]]:
    from rosbags.highlevel import AnyReader

    got: dict[str, list[tuple[int, Any]]] = {}
    with AnyReader([out]) as reader:
        for conn, t, raw in reader.messages():
            got.setdefault(conn.topic, []).append((t, reader.deserialize(raw, conn.msgtype)))
        types = {c.topic: c.msgtype for c in reader.connections}
    assert types["/vpr/pose"] == "geometry_msgs/msg/PoseWithCovarianceStamped"
    assert types["/vpr/answer"] == "std_msgs/msg/String"
    return got


def test_replayed_answers_are_the_http_answers(
    live: Any, scene_recording: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rec, _ = scene_recording(14)
    rec = replace(
        rec,
        photos=rec.photos[6:],
        stamps=rec.stamps[6:],
        positions=rec.positions[6:],
        orientations=rec.orientations[6:],
    )  # fmt: skip  (frames 7..14, 10 held out)
    bag = record_bag(tmp_path / "run", rec, "mcap")
    out = tmp_path / "answers"
    argv = ["client", "replay-bag", str(bag), "--image-topic", "/camera/image_raw/compressed",
            "--odom-topic", "/odom", "--session", "bag-1", "--out", str(out), "--url", live.url,
            "--rate", "0"]  # fmt: skip
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "frames 8" in printed and "errors 0" in printed
    got = _read(out)
    answers = [(t, json.loads(m.data)) for t, m in got["/vpr/answer"]]
    assert [t for t, _ in answers] == rec.stamps.tolist()  # each frame's own stamp
    poses = dict(got["/vpr/pose"])
    tracks = dict(got.get("/vpr/track", []))
    assert sum(b["localized"] for _, b in answers) >= 6 and len(poses) >= 6
    for t, body in answers:
        assert body["track"]["frames"] >= 1  # one session: the track moved with every frame
        expected = answer_poses(body)
        assert (t in poses) == ("/vpr/pose" in expected) == body["localized"]
        assert (t in tracks) == ("/vpr/track" in expected)
        for topic, msgs in (("/vpr/pose", poses), ("/vpr/track", tracks)):
            if t not in msgs:
                continue
            msg = msgs[t]
            p, q, cov = expected[topic]
            assert msg.header.frame_id == "map"
            assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == t
            pp, qq = msg.pose.pose.position, msg.pose.pose.orientation
            assert [pp.x, pp.y, pp.z] == pytest.approx(p.tolist(), abs=1e-12)
            assert [qq.w, qq.x, qq.y, qq.z] == pytest.approx(q.tolist(), abs=1e-12)
            np.testing.assert_allclose(msg.pose.covariance, cov)
        if body["localized"]:
            src = body["pose"] or body["estimate"]
            msg = poses[t]
            assert msg.pose.pose.position.x == pytest.approx(src["position"]["x"], abs=1e-12)
            var = msg.pose.covariance[0]
            if src.get("covariance") is not None:  # the answer's own, x first in 3x3 and 6x6
                assert var == pytest.approx(float(src["covariance"][0]))
            else:  # none in the answer: the stated fallback
                sigma = POSE_SIGMA_M if body["pose"] else PLACE_SIGMA_M
                assert math.sqrt(var) == pytest.approx(sigma)


def test_covariance_from_the_answer_wins() -> None:
    body = {
        "localized": True,
        "pose": {
            "position": {"x": 1, "y": 2, "z": 3},
            "orientation": [1, 0, 0, 0],
            "covariance": np.eye(6).ravel().tolist(),
        },  # fmt: skip
        "track": {
            "localized": True,
            "position": {"x": 1, "y": 2, "z": 3},
            "covariance": (2 * np.eye(3)).tolist(),
        },  # fmt: skip
    }
    got = answer_poses(body)
    np.testing.assert_allclose(got["/vpr/pose"][2], np.eye(6).ravel())
    track = got["/vpr/track"][2].reshape(6, 6)
    np.testing.assert_allclose(track[:3, :3], 2 * np.eye(3))  # the position block given
    assert track[3, 3] == 1e6  # the rotation unknown
    assert answer_poses({"localized": False, "reason": "x"}) == {}


def test_bad_inputs_are_clear_errors(
    live: Any, scene_recording: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rec, _ = scene_recording(3)
    bag = record_bag(tmp_path / "run", rec, "mcap")
    exists = tmp_path / "exists"
    exists.mkdir()
    base = ["client", "replay-bag", str(bag), "--url", live.url, "--rate", "0"]
    topic = ["--image-topic", "/camera/image_raw/compressed"]
    cases = [
        ([*topic, "--session", "s1", "--out", str(exists)], "exists"),
        ([*topic, "--session", "bad id!", "--out", str(tmp_path / "a")], "--session"),
        ([*topic, "--session", "s1", "--out", str(tmp_path / "a"), "--rate", "-1"], "--rate"),
        (
            ["--image-topic", "/odom", "--session", "s1", "--out", str(tmp_path / "a")],
            "is nav_msgs/msg/Odometry",
        ),  # fmt: skip
        (
            [
                *topic,
                "--odom-topic",
                "/camera/camera_info",
                "--session",
                "s1",
                "--out",
                str(tmp_path / "a"),
            ],
            "the odometry must be",
        ),  # fmt: skip
    ]
    for extra, message in cases:
        assert main([*base, *extra]) == 2
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err
    assert not (tmp_path / "a").exists()  # nothing written for a refused replay
    (mcap,) = bag.glob("*.mcap")
    mcap.write_bytes(mcap.read_bytes()[:2000])
    assert main([*base, *topic, "--session", "s1", "--out", str(tmp_path / "b")]) == 2
    assert "cut short or damaged" in capsys.readouterr().err
