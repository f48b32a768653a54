"""POST /localize over a real loopback server: answers, fields, and every bad input."""

from __future__ import annotations

import io
import json
import logging
import struct
import time
import zlib
from typing import Any

import cv2
import httpx
import numpy as np
import pytest
from PIL import Image


def _post_jpeg(client: httpx.Client, data: bytes, **params: object) -> httpx.Response:
    return client.post("/localize", content=data, headers={"content-type": "image/jpeg"},
                       params=params)  # fmt: skip


@pytest.mark.parametrize("which", [0, 2])
def test_held_out_photo_has_its_neighbour_first(
    live: Any, client: httpx.Client, which: int
) -> None:
    sequence = live.held_out[which]
    r = _post_jpeg(client, live.jpeg(sequence))
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["localized"] is True and body["reason"] is None
    best = body["matches"][0]
    assert best["name"] in {f"{sequence - 1:04d}.png", f"{sequence + 1:04d}.png"}
    assert best["rank"] == 1 and best["score"] >= 12


def test_answer_fields(live: Any, client: httpx.Client) -> None:
    r = _post_jpeg(client, live.jpeg(31), k=6)
    body = r.json()
    assert set(body) >= {"localized", "reason", "matches", "averages", "estimate", "timing_ms",
                         "map"}  # fmt: skip
    assert [m["rank"] for m in body["matches"]] == [1, 2, 3, 4, 5, 6]
    m = body["matches"][0]
    assert set(m) == {
        "rank", "image_id", "name", "label", "score", "position", "orientation", "inliers",
        "confidence",
    }  # fmt: skip
    assert 0.5 < m["confidence"] <= 1.0
    assert set(m["position"]) == {"x", "y", "z"} and len(m["orientation"]) == 4
    assert [a["n"] for a in body["averages"]] == [1, 2, 3, 4]
    xs = [mm["position"]["x"] for mm in body["matches"][:3]]
    assert body["averages"][2]["position"]["x"] == pytest.approx(np.mean(xs))
    est = body["estimate"]
    assert body["averages"][est["n"] - 1]["position"] == est["position"]
    assert est["method"] in {"best", "mean_top2", "mean_top3", "mean_top4"}
    t = body["timing_ms"]
    assert set(t) == {"decode", "features", "search", "verify", "pose", "knn", "total", "track"}
    assert 0 < t["knn"] <= t["search"]  # the k-NN search is part of the scoring
    assert t["track"] is None and body["track"] is None  # no session
    parts = t["decode"] + t["features"] + t["search"] + t["verify"] + t["pose"]
    assert t["total"] >= parts - 1e-6
    assert body["map"]["name"] == "api-small" and body["map"]["generation"] >= 1


def test_multipart_and_raw_bodies_agree(live: Any, client: httpx.Client) -> None:
    data = live.jpeg(17)
    raw = _post_jpeg(client, data, k=3).json()
    multi = client.post("/localize", params={"k": 3},
                        files={"image": ("f.jpg", data, "image/jpeg")}).json()  # fmt: skip
    assert [m["image_id"] for m in raw["matches"]] == [m["image_id"] for m in multi["matches"]]
    assert [m["score"] for m in raw["matches"]] == [m["score"] for m in multi["matches"]]


def test_png_upload_and_k1(live: Any, client: httpx.Client) -> None:
    data = live.photo(5).read_bytes()
    r = client.post("/localize", params={"k": 1}, content=data,
                    headers={"content-type": "image/png"})  # fmt: skip
    body = r.json()
    assert r.status_code == 200 and len(body["matches"]) == 1 and len(body["averages"]) == 1
    assert body["matches"][0]["name"] == "0005.png"


def test_flat_image_is_not_localized(client: httpx.Client) -> None:
    ok, buf = cv2.imencode(".png", np.full((240, 320), 128, np.uint8))
    r = client.post("/localize", content=buf.tobytes(), headers={"content-type": "image/png"})
    body = r.json()
    assert r.status_code == 200
    assert body["localized"] is False and "too few features" in body["reason"]
    assert body["estimate"] is None and body["averages"] == []


def _png(w: int, h: int) -> bytes:
    buf = io.BytesIO()
    Image.new("L", (w, h)).save(buf, format="PNG")
    return buf.getvalue()


def _png_header_only(w: int, h: int) -> bytes:
    """A PNG that declares w x h in its header with next to no data behind it."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        crc = zlib.crc32(kind + data) & 0xFFFFFFFF
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", crc)

    header = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header)
            + chunk(b"IDAT", zlib.compress(bytes(64))) + chunk(b"IEND", b""))  # fmt: skip


def _truncated_jpeg(live: Any) -> bytes:
    data = live.jpeg(3)
    return data[: len(data) // 2]


BAD = {
    "empty body": (lambda live: b"", "image/jpeg", 400, "empty"),
    "not an image": (lambda live: b"hello, this is text" * 20, "image/jpeg", 400, "not a readable"),
    "truncated jpeg": (_truncated_jpeg, "image/jpeg", 400, "truncated"),
    "truncated png": (lambda live: live.photo(3).read_bytes()[:5000],
                      "image/png", 400, "truncated"),
    "too many pixels": (lambda live: _png(3000, 2000), "image/png", 413, "VPR_MAX_PIXELS"),
    "pixel bomb header": (lambda live: _png_header_only(30000, 30000),
                          "image/png", 413, "VPR_MAX_PIXELS"),
    "wrong content type": (lambda live: b"{}", "application/json", 415, "content type"),
    "text content type": (lambda live: b"abc", "text/plain", 415, "content type"),
}  # fmt: skip


@pytest.mark.parametrize("case", list(BAD))
def test_bad_raw_inputs(live: Any, client: httpx.Client, case: str) -> None:
    make, ctype, status, words = BAD[case]
    r = client.post("/localize", content=make(live), headers={"content-type": ctype})
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith("application/json")
    assert words in r.json()["detail"]


def test_body_over_the_limit_declared(live: Any, client: httpx.Client) -> None:
    big = bytes(live.settings.max_upload_bytes + 1000)
    r = client.post("/localize", content=big, headers={"content-type": "image/jpeg"})
    assert r.status_code == 413 and "VPR_MAX_UPLOAD_MB" in r.json()["detail"]


def test_body_over_the_limit_streamed(client: httpx.Client) -> None:
    """A chunked body (no Content-Length) is cut off once it passes the limit."""
    sent = {"chunks": 0}

    def chunks():
        for _ in range(64):  # 64 x 64 KiB = 4 MiB, 16 x the limit
            sent["chunks"] += 1
            yield bytes(64 * 1024)

    r = client.post("/localize", content=chunks(), headers={"content-type": "image/jpeg"})
    assert r.status_code == 413 and "VPR_MAX_UPLOAD_MB" in r.json()["detail"]


def test_missing_multipart_field(live: Any, client: httpx.Client) -> None:
    data = live.jpeg(3)
    r = client.post("/localize", files={"photo": ("f.jpg", data, "image/jpeg")})
    assert r.status_code == 400 and "'image'" in r.json()["detail"]


def test_multipart_field_not_a_file(client: httpx.Client) -> None:
    r = client.post("/localize", data={"image": "not a file"}, files={"x": ("a", b"b")})
    assert r.status_code == 400 and "file" in r.json()["detail"]


@pytest.mark.parametrize("k", ["0", "21", "-3", "abc", "2.5"])
def test_k_out_of_range(live: Any, client: httpx.Client, k: str) -> None:
    data = live.jpeg(3)
    r = client.post(f"/localize?k={k}", content=data, headers={"content-type": "image/jpeg"})
    assert r.status_code == 422, r.text
    assert isinstance(r.json()["detail"], str) and "k" in r.json()["detail"]


def test_unknown_backend(live: Any, client: httpx.Client) -> None:
    r = _post_jpeg(client, live.jpeg(3), backend="sift")
    assert r.status_code == 422 and "valid backends" in r.json()["detail"]


def test_one_json_log_line_per_request(
    client: httpx.Client, caplog: pytest.LogCaptureFixture
) -> None:
    def access_lines() -> list[dict]:
        return [json.loads(r.getMessage()) for r in caplog.records if r.name == "app.api.access"]

    with caplog.at_level(logging.INFO, logger="app.api.access"):
        client.get("/health", headers={"Authorization": "Bearer secret-not-to-log"})
        for _ in range(200):  # the server logs just after the answer has gone out
            if any(line["path"] == "/health" for line in access_lines()):
                break
            time.sleep(0.01)
    lines = [line for line in access_lines() if line["path"] == "/health"]
    assert {"method": "GET", "path": "/health", "status": 200}.items() <= lines[-1].items()
    assert "ms" in lines[-1]
    assert "secret-not-to-log" not in caplog.text


def test_icp_bp_on_a_map_without_3d_points(live: Any, client: httpx.Client) -> None:
    """The served map has no 3D points: ICP-BP cannot run on it (422, saying why)."""
    r = _post_jpeg(client, live.jpeg(7), backend="icp_bp")
    assert r.status_code == 422, r.text
    assert "no 3D points" in r.json()["detail"] and "surf or emd" in r.json()["detail"]


def test_emd_backend_ranks_by_distance(live: Any, client: httpx.Client) -> None:
    r = _post_jpeg(client, live.jpeg(7), backend="emd", k=3)
    body = r.json()
    assert r.status_code == 200 and body["backend"] == "emd" and body["localized"]
    scores = [m["score"] for m in body["matches"]]
    assert scores == sorted(scores)  # distances: lower is better
    assert body["matches"][0]["name"] == "0007.png"  # its own photo, re-encoded as JPEG
    assert body["estimate"] is not None and body["reason"] is None


def test_emd_refuses_a_flat_grey_photo(client: httpx.Client) -> None:
    """EMD always ranks the references; on a photo unlike all of them it says it cannot tell."""
    import cv2

    ok, buf = cv2.imencode(".png", np.full((240, 320), 128, np.uint8))
    r = client.post("/localize?backend=emd", content=buf.tobytes(),
                    headers={"content-type": "image/png"})  # fmt: skip
    body = r.json()
    assert r.status_code == 200 and body["localized"] is False and body["estimate"] is None
    assert "histogram" in body["reason"]
