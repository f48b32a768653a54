"""POST /localize answers the photo's pose: camera parameters, the map's camera, refusals."""

from __future__ import annotations

from typing import Any

import cv2
import httpx
import numpy as np
import pytest

from app.maps.cameras import camera_of, scale_intrinsics
from app.maps.importers import load_source
from app.rotations import rotation_angle_deg


@pytest.fixture(scope="module")
def truth(live: Any) -> dict[int, Any]:
    return {im.sequence: im for im in load_source(live.scene_dir).images}


def _post(client: httpx.Client, data: bytes, **params: object) -> httpx.Response:
    return client.post(
        "/localize", content=data, headers={"content-type": "image/jpeg"}, params=params
    )


def _error(body: dict, im: Any) -> tuple[float, float]:
    cam = camera_of(im.intrinsics, im.orientation, im.position)
    p = body["pose"]
    C = np.array([p["position"][a] for a in "xyz"])
    from app.rotations import matrix_from_quaternion

    return float(np.linalg.norm(C - cam.C)), rotation_angle_deg(
        matrix_from_quaternion(np.array(p["orientation"])), cam.R
    )


def test_pose_with_the_photo_intrinsics(live: Any, client: httpx.Client, truth: dict) -> None:
    seq = live.held_out[1]
    fx, fy, cx, cy = (float(v) for v in truth[seq].intrinsics)
    r = _post(client, live.jpeg(seq), fx=fx, fy=fy, cx=cx, cy=cy)
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["pose_reason"] is None and body["pose"]["method"] == "pnp"
    assert set(body["pose"]) == {
        "position", "orientation", "inliers", "reprojection_px", "method", "covariance"
    }  # fmt: skip
    # 6x6 row-major, REP 103 order: metres then radians; symmetric, positive definite
    cov = np.array(body["pose"]["covariance"]).reshape(6, 6)
    np.testing.assert_allclose(cov, cov.T, rtol=1e-9, atol=1e-15)
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    sd = np.sqrt(np.diag(cov))
    assert np.all((sd[:3] > 1e-4) & (sd[:3] < 0.5)) and np.all((sd[3:] > 1e-6) & (sd[3:] < 0.05))
    assert body["pose"]["inliers"] >= 30 and body["pose"]["reprojection_px"] < 2
    d, a = _error(body, truth[seq])
    assert d < 0.4 and a < 0.5
    assert all(isinstance(m["inliers"], int) for m in body["matches"])
    assert body["timing_ms"]["pose"] > 0


def test_pose_of_a_photo_at_another_size(live: Any, client: httpx.Client, truth: dict) -> None:
    seq = live.held_out[2]
    img = cv2.resize(cv2.imread(str(live.photo(seq))), (640, 480), interpolation=cv2.INTER_LINEAR)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])
    assert ok
    fx, fy, cx, cy = scale_intrinsics(truth[seq].intrinsics, 2.0)
    body = _post(client, buf.tobytes(), fx=fx, fy=fy, cx=cx, cy=cy).json()
    assert body["pose"] is not None, body["pose_reason"]
    d, _ = _error(body, truth[seq])
    assert d < 0.5
    # the map's own camera, scaled alike
    body = _post(client, buf.tobytes()).json()
    assert body["pose"] is not None, body["pose_reason"]
    assert _error(body, truth[seq])[0] < 0.5


def test_rerank_orders_matches_by_inliers(live: Any, client: httpx.Client) -> None:
    body = _post(client, live.jpeg(live.held_out[0]), k=5, rerank="true").json()
    counts = [m["inliers"] for m in body["matches"]]
    assert counts == sorted(counts, reverse=True)
    assert [m["rank"] for m in body["matches"]] == [1, 2, 3, 4, 5]


@pytest.mark.parametrize(
    "params, message",
    [
        ({"fx": 300.0}, "need all four of fx, fy, cx, cy"),
        ({"fx": 0, "fy": 300, "cx": 160, "cy": 120}, "fx"),
        ({"fx": 300, "fy": -1, "cx": 160, "cy": 120}, "fy"),
        ({"fx": "nan", "fy": 300, "cx": 160, "cy": 120}, "fx"),
        ({"fx": 300, "fy": 300, "cx": "inf", "cy": 120}, "cx"),
        ({"fx": 300, "fy": 300, "cx": 160, "cy": "abc"}, "cy"),
    ],
)
def test_bad_intrinsics_are_422(
    live: Any, client: httpx.Client, params: dict, message: str
) -> None:
    r = _post(client, live.jpeg(live.held_out[0]), **params)
    assert r.status_code == 422, r.text
    assert message in r.json()["detail"]


def test_a_photo_of_nothing_has_no_pose(client: httpx.Client) -> None:
    noise = np.random.default_rng(1).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    ok, buf = cv2.imencode(".jpg", noise)
    body = _post(client, buf.tobytes(), fx=300, fy=300, cx=159.5, cy=119.5).json()
    assert body["localized"] is False and body["pose"] is None
    assert body["pose_reason"].startswith("not localized")


def test_admin_add_checks_intrinsics(live: Any, admin: httpx.Client) -> None:
    r = admin.post(
        "/admin/references",
        files={"image": ("a.jpg", live.jpeg(live.held_out[0]), "image/jpeg")},
        data={"x": "1", "y": "2", "z": "1.6", "fx": "300"},
    )
    assert r.status_code == 422 and "fx, fy, cx, cy" in r.json()["detail"]


def test_pose_false_skips_only_the_pose(live: Any, client: httpx.Client) -> None:
    """Without the pose the answer is place recognition's: the same references in the same
    order, with their two-view (fundamental-matrix) inliers instead of PnP ones."""
    data = live.jpeg(live.held_out[1])
    off = _post(client, data, pose="false").json()
    on = _post(client, data).json()
    assert off["pose"] is None and off["pose_reason"] == "not sought (pose=false)"
    assert off["localized"] is True and off["matches"][0]["inliers"] >= 15
    assert [m["image_id"] for m in off["matches"]] == [m["image_id"] for m in on["matches"]]
    assert off["n_features"] <= on["n_features"]  # fewer keypoints described without pose


def test_bench_pose_against_the_live_server(
    live: Any, truth: dict, tmp_path: Any, capsys: pytest.CaptureFixture
) -> None:
    import csv
    import json

    from app.cli import main

    (tmp_path / "images").mkdir()
    with open(tmp_path / "poses.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["name", "label", "x", "y", "z", "qw", "qx", "qy", "qz", "fx", "fy", "cx", "cy"])
        for seq in live.held_out:
            im = truth[seq]
            cv2.imwrite(str(tmp_path / "images" / im.name), cv2.imread(str(im.path)))
            w.writerow([im.name, "", *im.position, *im.orientation, *im.intrinsics])
    code = main(["bench", "pose", "--map", str(live.map_dir), "--queries", str(tmp_path),
                 "--url", live.url, "--rounds", "1"])  # fmt: skip
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["requests_per_kind"] == 3 and out["poses"] == 3 and out["size"] == "320x240"
    assert out["server_ms_medians"]["on"]["pose"] > 0 == out["server_ms_medians"]["off"]["pose"]
