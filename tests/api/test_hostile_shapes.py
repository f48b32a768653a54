"""Photos that would be misread or blow up: odd shapes, EXIF orientation, JPEGs short of
their declared rows; over HTTP against real servers on loopback."""

from __future__ import annotations

import io
import struct
import time
from typing import Any

import cv2
import httpx
import numpy as np
import pytest
from PIL import Image

from app.api.photos import decode_cost, read_header
from app.describe.orientation import upright
from tests.api.conftest import TOKEN, peak_rss_mb, serve_process


def _png(gray: np.ndarray) -> bytes:
    return cv2.imencode(".png", gray)[1].tobytes()


def _post(url: str, data: bytes, ctype: str = "image/png", **params: Any) -> httpx.Response:
    return httpx.post(f"{url}/localize", content=data, headers={"content-type": ctype},
                      params=params, timeout=120)  # fmt: skip


# -- case 1: memory follows the pixels at work, after every resize ---------------------------
def test_tall_thin_photos_are_bounded_after_the_resize_to_the_working_width(
    robust_map_dir: Any,
) -> None:
    """1x128 and 1x200 strips (a few hundred bytes) once became 640x81920 and more before
    SURF, +2-3 GB; now the enlargement stops at 2.5 working widths high."""
    rng = np.random.default_rng(1)
    strips = [rng.integers(0, 255, (h, w), dtype=np.uint8) for w, h in
              ((1, 128), (1, 200), (2, 20000), (3, 60000))]  # fmt: skip
    with serve_process(robust_map_dir, {"VPR_ADMIN_TOKEN": TOKEN}) as (url, proc):
        start = peak_rss_mb(proc.pid)
        for strip in strips:
            r = _post(url, _png(strip))
            assert r.status_code == 200, r.text
            assert r.json()["localized"] is False
        added = httpx.post(
            f"{url}/admin/references",
            headers={"Authorization": f"Bearer {TOKEN}"},
            files={"image": ("strip.png", _png(strips[1]), "image/png")},
            data={"x": "0", "y": "0", "z": "0"},
            timeout=120,
        )
        assert added.status_code == 422 and "SURF keypoints" in added.json()["detail"]
        grown = peak_rss_mb(proc.pid) - start
    assert grown < 150, f"peak RSS grew {grown:.0f} MB"


def test_the_price_is_the_pixels_at_work() -> None:
    """A photo enlarged to the working width costs its enlarged pixels; a strip, what is
    left of it once bounded; a whole-decoded format, a quarter of its full size more."""
    small = read_header(_png(np.zeros((240, 320), np.uint8)), 10**8)
    assert decode_cost(small, 1600) == 320 * 240 + 320 * 240 // 4
    assert decode_cost(small, 1600, working_width=640) == 640 * 480 + 320 * 240 // 4
    strip = read_header(_png(np.zeros((128, 1), np.uint8)), 10**8)
    assert decode_cost(strip, 1600, working_width=640) == 12 * 1600 + 128 // 4


def test_photo_described_above_max_pixels_is_413() -> None:
    from dataclasses import dataclass

    from app.api.photos import work_cost
    from app.describe.config import ExtractConfig
    from app.errors import ImageTooLarge

    @dataclass
    class WideMap:  # a map whose working width makes a 320x240 photo 3 MP at work
        extract_config: ExtractConfig

    wide = WideMap(ExtractConfig(working_width=2000))
    header = read_header(_png(np.zeros((240, 320), np.uint8)), 10**8)
    assert work_cost(header, 1600, 10**7, wide) >= 2000 * 1500
    with pytest.raises(ImageTooLarge, match="2000x1500 = 3000000 pixels.*VPR_MAX_PIXELS"):
        work_cost(header, 1600, 2_000_000, wide)


# -- case 8: EXIF orientation, applied to queries and references -----------------------------
def _stored_as(upright_rgb: np.ndarray, orientation: int) -> np.ndarray:
    """The pixels a camera stores for an upright view with that orientation tag."""
    turns = {1: 0, 3: 2, 6: 1, 8: -1}[orientation]
    return np.ascontiguousarray(np.rot90(upright_rgb, k=turns))


def _jpeg_with_orientation(rgb: np.ndarray, orientation: int) -> bytes:
    exif = Image.Exif()
    exif[0x0112] = orientation
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, "JPEG", quality=92, exif=exif)
    return buf.getvalue()


@pytest.mark.parametrize("orientation", [3, 6, 8])
def test_exif_orientation_is_applied_to_a_query(robust: Any, orientation: int) -> None:
    """On a map of upright SURF features a photo stored turned once answered ``localized:
    false`` with a wrong top match."""
    live = robust
    sequence = live.held_out[1]
    rgb = cv2.cvtColor(cv2.imread(str(live.photo(sequence))), cv2.COLOR_BGR2RGB)
    stored = _stored_as(rgb, orientation)
    assert np.array_equal(upright(stored[..., 0], orientation), rgb[..., 0])
    r = _post(live.url, _jpeg_with_orientation(stored, orientation), "image/jpeg")
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["image"]["exif_orientation"] == orientation
    assert (body["image"]["width"], body["image"]["height"]) == (320, 240)
    assert body["localized"] is True, body["reason"]
    assert body["matches"][0]["name"] in {f"{sequence - 1:04d}.png", f"{sequence + 1:04d}.png"}


def test_exif_orientation_is_applied_to_an_added_reference(private: Any) -> None:
    sequence = private.held_out[2]
    rgb = cv2.cvtColor(cv2.imread(str(private.photo(sequence))), cv2.COLOR_BGR2RGB)
    headers = {"Authorization": f"Bearer {TOKEN}"}
    with httpx.Client(base_url=private.url, headers=headers, timeout=120) as admin:
        added = admin.post(
            "/admin/references",
            files={
                "image": ("turned.jpg", _jpeg_with_orientation(_stored_as(rgb, 6), 6), "image/jpeg")
            },  # fmt: skip
            data={"x": "1", "y": "2", "z": "3", "name": "turned.jpg"},
        )
        assert added.status_code == 201, added.text
        image_id = added.json()["id"]
        items = admin.get("/admin/references", params={"limit": 1000}).json()["items"]
        row = next(i for i in items if i["id"] == image_id)
        assert (row["width"], row["height"]) == (320, 240)  # stored upright
        r = _post(private.url, private.jpeg(sequence), "image/jpeg")
        assert r.json()["matches"][0]["image_id"] == image_id
        job = admin.post("/admin/index/rebuild").json()["job_id"]  # read back from disk
        while (state := admin.get(f"/admin/jobs/{job}").json())["state"] in ("queued", "running"):
            time.sleep(0.1)
        assert state["state"] == "succeeded", state
        r = _post(private.url, private.jpeg(sequence), "image/jpeg")
        assert r.json()["matches"][0]["image_id"] == image_id


# -- case 9: a JPEG short of the rows it declares --------------------------------------------
def _taller_than_its_data(data: bytes, rows: int) -> bytes:
    out = bytearray(data)
    sof = out.find(b"\xff\xc0")
    assert sof > 0
    out[sof + 5 : sof + 7] = struct.pack(">H", rows)
    return bytes(out)


def test_jpeg_declaring_more_rows_than_its_data_is_refused(live: Any) -> None:
    good = live.jpeg(live.held_out[0])
    r = _post(live.url, good, "image/jpeg")
    assert r.status_code == 200
    said = {
        "JPEG image is corrupt (premature end of data segment); send an undamaged file": (
            _taller_than_its_data(good, 480)
        ),
        "JPEG image is truncated: the file ends before its picture does; send the whole file": (
            good[: len(good) // 2]
        ),
    }
    for detail, bad in said.items():
        r = _post(live.url, bad, "image/jpeg")
        assert r.status_code == 400, r.text
        assert r.json()["detail"] == detail
    r = httpx.post(
        f"{live.url}/admin/references",
        headers={"Authorization": f"Bearer {TOKEN}"},
        files={"image": ("short.jpg", _taller_than_its_data(good, 480), "image/jpeg")},
        data={"x": "0", "y": "0", "z": "0"},
        timeout=60,
    )
    assert r.status_code == 400 and "JPEG image is corrupt" in r.json()["detail"], r.text
