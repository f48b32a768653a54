"""Hostile and careless clients against a real server: big photos, load, slow sockets.

The corpus of the cases that once failed (a 3 KB 1-bit PNG of 5000x5000, 16 clients at
once, a body shorter than its Content-Length, 3 bytes/s, a client that goes away, MPO),
plus variants. Slow clients use raw sockets on the ``tight`` server (1 s read deadlines).
"""

from __future__ import annotations

import io
import json
import logging
import re
import socket
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import cv2
import httpx
import numpy as np
import pytest
from PIL import Image

from tests.api.conftest import TIGHT_SIDE


def _host_port(url: str) -> tuple[str, int]:
    host, port = url.removeprefix("http://").split(":")
    return host, int(port)


def _read_all(sock: socket.socket, timeout: float) -> tuple[bytes, float]:
    """Everything the server sends until it closes (or ``timeout``); seconds until closed."""
    t0 = time.perf_counter()
    sock.settimeout(timeout)
    out = b""
    try:
        while chunk := sock.recv(65536):
            out += chunk
    except (TimeoutError, ConnectionResetError):
        pass
    return out, time.perf_counter() - t0


def _read_response(sock: socket.socket, timeout: float) -> bytes:
    """One HTTP response (status line, headers and a Content-Length body), however it is cut
    into segments, without waiting for the connection to close."""
    sock.settimeout(timeout)
    out = b""
    while b"\r\n\r\n" not in out:
        chunk = sock.recv(65536)
        if not chunk:
            return out
        out += chunk
    head, _, body = out.partition(b"\r\n\r\n")
    length = next(
        (int(line.split(b":")[1]) for line in head.split(b"\r\n")
         if line.lower().startswith(b"content-length:")),
        0,
    )  # fmt: skip
    while len(body) < length and (chunk := sock.recv(65536)):
        body += chunk
    return head + b"\r\n\r\n" + body


def _metric(url: str, prefix: str) -> float:
    text = httpx.get(f"{url}/metrics").text
    return sum(float(line.split()[-1]) for line in text.splitlines() if line.startswith(prefix))


def _post(url: str, data: bytes, ctype: str = "image/jpeg", **params: Any) -> httpx.Response:
    return httpx.post(f"{url}/localize", content=data, headers={"content-type": ctype},
                      params=params, timeout=60)  # fmt: skip


def _enlarged_jpeg(live: Any, sequence: int, size: tuple[int, int], quality: int = 90) -> bytes:
    img = cv2.resize(cv2.imread(str(live.photo(sequence))), size, interpolation=cv2.INTER_CUBIC)
    return cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])[1].tobytes()


# -- bounded work ----------------------------------------------------------------------------
def test_one_bit_png_of_25_megapixels_is_reduced(tight: Any) -> None:
    """3 KB on the wire, 5000x5000 declared: decoded at 8 bits and reduced to the working size."""
    buf = io.BytesIO()
    Image.new("1", (5000, 5000)).save(buf, format="PNG")
    assert len(buf.getvalue()) < 4000
    r = _post(tight.url, buf.getvalue(), "image/png")
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["image"] == {"width": 5000, "height": 5000, "working_width": TIGHT_SIDE,
                             "working_height": TIGHT_SIDE, "exif_orientation": 1}  # fmt: skip
    assert body["localized"] is False and "too few features" in body["reason"]


def test_25_megapixel_jpeg_is_decoded_reduced_and_localizes(tight: Any) -> None:
    sequence = tight.held_out[2]
    data = _enlarged_jpeg(tight, sequence, (5773, 4330))
    r = _post(tight.url, data)
    assert r.status_code == 200, r.text
    body = r.json()
    assert (body["image"]["working_width"], body["image"]["working_height"]) == (320, 240)
    assert body["localized"] is True
    assert body["matches"][0]["name"] in {f"{sequence - 1:04d}.png", f"{sequence + 1:04d}.png"}


def test_many_clients_at_once_get_200_or_503_with_retry_after(tight: Any) -> None:
    """One at work, one waiting: the rest are turned away at once, and say when to retry."""
    img = cv2.resize(cv2.imread(str(tight.photo(7))), (2400, 1800), interpolation=cv2.INTER_CUBIC)
    data = cv2.imencode(".png", img)[1].tobytes()  # PNG: decoded whole, so each takes a while
    before = _metric(tight.url, "vpr_localize_rejected_total")
    with ThreadPoolExecutor(8) as pool:
        answers = list(pool.map(lambda _: _post(tight.url, data, "image/png"), range(8)))
    statuses = [r.status_code for r in answers]
    assert set(statuses) <= {200, 503}, statuses
    assert 503 in statuses and statuses.count(200) >= 2, statuses
    for r in answers:
        if r.status_code == 503:
            assert int(r.headers["retry-after"]) >= 1
            assert "VPR_MAX_INFLIGHT=1" in r.json()["detail"]
    assert _metric(tight.url, "vpr_localize_rejected_total") - before == statuses.count(503)


# -- slow and broken clients ----------------------------------------------------------------
HEAD = (
    b"POST /localize HTTP/1.1\r\nHost: test\r\nContent-Type: image/jpeg\r\n"
    b"Content-Length: %d\r\n\r\n"
)


def test_body_shorter_than_its_content_length_is_dropped_at_the_deadline(tight: Any) -> None:
    with socket.create_connection(_host_port(tight.url)) as sock:
        sock.sendall(HEAD % 5000 + b"\xff\xd8" + bytes(98))
        answer, seconds = _read_all(sock, timeout=10)
    assert answer.startswith(b"HTTP/1.1 408 "), answer[:80]
    assert b"VPR_READ_TIMEOUT_S" in answer and b"connection: close" in answer.lower()
    assert 0.8 < seconds < 5


def test_body_at_three_bytes_a_second_is_dropped_at_the_deadline(tight: Any) -> None:
    before = _metric(tight.url, 'vpr_read_timeouts_total{phase="body"}')
    with socket.create_connection(_host_port(tight.url)) as sock:
        sock.sendall(HEAD % 100_000)
        stop = threading.Event()

        def dribble() -> None:
            while not stop.wait(1 / 3):
                try:
                    sock.sendall(b"\x00")
                except OSError:
                    return

        t = threading.Thread(target=dribble)
        t.start()
        answer, seconds = _read_all(sock, timeout=10)
        stop.set()
        t.join()
    assert answer.startswith(b"HTTP/1.1 408 ") and 0.8 < seconds < 5
    assert _metric(tight.url, 'vpr_read_timeouts_total{phase="body"}') == before + 1
    assert _post(tight.url, tight.jpeg(31)).status_code == 200  # the server is unharmed


@pytest.mark.parametrize("sent", [b"POST /localize HTTP/1.1\r\nHost: te", b""])
def test_headers_that_never_complete_are_dropped_at_the_deadline(tight: Any, sent: bytes) -> None:
    with socket.create_connection(_host_port(tight.url)) as sock:
        sock.sendall(sent)
        answer, seconds = _read_all(sock, timeout=10)
    assert answer.startswith(b"HTTP/1.1 408 ") and b"headers not complete" in answer
    assert 0.8 < seconds < 5


def test_headers_at_three_bytes_a_second_are_dropped_at_the_deadline(tight: Any) -> None:
    request = HEAD % 10
    with socket.create_connection(_host_port(tight.url)) as sock:
        t0 = time.perf_counter()
        for i in range(0, len(request), 3):
            try:
                sock.sendall(request[i : i + 3])
            except OSError:
                break
            time.sleep(1 / 3)
            if time.perf_counter() - t0 > 4:
                break
        answer, _ = _read_all(sock, timeout=5)
        seconds = time.perf_counter() - t0
    assert answer.startswith(b"HTTP/1.1 408 "), answer[:80]
    assert seconds < 6


def test_client_that_goes_away_mid_upload_is_logged_not_a_500(
    live: Any, caplog: pytest.LogCaptureFixture
) -> None:
    route = 'vpr_requests_total{method="POST",route="/localize",status='
    gone = _metric(live.url, route + '"499"}')
    errors = _metric(live.url, route + '"500"}')
    with caplog.at_level(logging.INFO):
        for data in (live.jpeg(3)[:1000], b"--x\r\nContent-Disposition: form-data; name="):
            ctype = b"image/jpeg" if data[:2] == b"\xff\xd8" else b"multipart/form-data; boundary=x"
            head = HEAD.replace(b"image/jpeg", ctype) % 100_000
            with socket.create_connection(_host_port(live.url)) as sock:
                sock.sendall(head + data)
                time.sleep(0.2)
        deadline = time.time() + 10
        while _metric(live.url, route + '"499"}') < gone + 2 and time.time() < deadline:
            time.sleep(0.05)
    assert _metric(live.url, route + '"499"}') == gone + 2
    assert _metric(live.url, route + '"500"}') == errors
    lines = [r.getMessage() for r in caplog.records if r.name == "app.api.access"]
    assert any('"status": 499' in line and "client went away" in line for line in lines)
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR or r.exc_info]


# -- multi-frame images ---------------------------------------------------------------------
def _frames(live: Any, sequence: int) -> tuple[Image.Image, Image.Image]:
    photo = Image.open(live.photo(sequence)).convert("RGB")
    flat = Image.new("RGB", photo.size, (128, 128, 128))
    return photo, flat


@pytest.mark.filterwarnings("ignore:Corrupt EXIF data")  # PIL reading its own 2-page TIFF
@pytest.mark.parametrize(("fmt", "ctype"), [("MPO", "image/jpeg"), ("GIF", "image/gif"),
                                            ("TIFF", "image/tiff")])  # fmt: skip
def test_multi_frame_image_localizes_on_its_first_frame(
    live: Any, client: httpx.Client, fmt: str, ctype: str
) -> None:
    sequence = live.held_out[0]
    photo, flat = _frames(live, sequence)
    for first, second, localized in ((photo, flat, True), (flat, photo, False)):
        buf = io.BytesIO()
        extra = {"compression": "tiff_lzw"} if fmt == "TIFF" else {}
        first.save(buf, format=fmt, save_all=True, append_images=[second], **extra)
        assert Image.open(io.BytesIO(buf.getvalue())).n_frames == 2
        r = client.post("/localize", content=buf.getvalue(), headers={"content-type": ctype})
        assert r.status_code == 200, r.text
        body = r.json()
        assert body["localized"] is localized, body["reason"]
        if localized:
            near = {f"{sequence - 1:04d}.png", f"{sequence + 1:04d}.png"}
            assert body["matches"][0]["name"] in near


# -- a map is checked before it is served ----------------------------------------------------
def test_map_with_a_wrong_dimension_is_never_ready(api_map_dir: Any, tmp_path: Any) -> None:
    import shutil

    from app.settings import Settings
    from tests.api.conftest import serve

    map_dir = tmp_path / "map"
    shutil.copytree(api_map_dir, map_dir)
    manifest = json.loads((map_dir / "manifest.json").read_text())
    (map_dir / "manifest.json").write_text(json.dumps({**manifest, "dim": 128}))
    with serve(Settings(map=map_dir), wait_ready=False) as url:
        deadline = time.time() + 30
        while (r := httpx.get(f"{url}/ready")).json()["status"] == "loading":
            assert time.time() < deadline
            time.sleep(0.05)
        assert r.status_code == 503 and r.json()["status"] == "failed"
        assert re.search(r"manifest\.json: dim 128.*64-D", r.json()["detail"])
        loc = httpx.post(f"{url}/localize", content=b"x", headers={"content-type": "image/jpeg"})
        assert loc.status_code == 503 and "manifest.json" in loc.json()["detail"]
        assert loc.headers["retry-after"]


def test_ready_reports_the_warm_up_localize(live: Any) -> None:
    from app.api.readiness import warm_up
    from app.maps.store import open_map

    result = warm_up(open_map(live.map_dir), TIGHT_SIDE)
    assert result["localized"] is True and result["photo"].endswith(".png")


def _png_start(w: int, h: int, idat: int) -> bytes:
    """The first bytes of a w x h PNG: signature, IHDR and the start of an IDAT chunk."""
    import struct
    import zlib

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    crc = struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))
    start = b"\x89PNG\r\n\x1a\n" + struct.pack(">I", len(ihdr)) + b"IHDR" + ihdr + crc
    return start + struct.pack(">I", idat) + b"IDAT"


def test_pixel_bomb_is_refused_before_its_body_is_read(tight: Any) -> None:
    first = _png_start(30000, 30000, 2_000_000) + bytes(70_000)
    head = HEAD.replace(b"image/jpeg", b"image/png") % 3_000_000
    with socket.create_connection(_host_port(tight.url)) as sock:
        sock.sendall(head + first)  # 70 KB of 3 MB: the rest never comes
        answer = _read_response(sock, timeout=5)
    assert answer.startswith(b"HTTP/1.1 413 ") and b"VPR_MAX_PIXELS" in answer


def test_a_photo_without_a_turn_is_refused_before_its_body_is_read(tight: Any) -> None:
    """With the turn and the queue taken by photos as costly, the next hears 503 after its
    first 64 KiB; the server discards the rest and keeps the connection."""
    ramp = np.tile(np.linspace(0, 255, 5000, dtype=np.float32), (5000, 1))
    slow = cv2.imencode(".png", cv2.merge([ramp, ramp.T, ramp]).astype(np.uint8))[1].tobytes()
    with ThreadPoolExecutor(2) as pool:
        busy = [pool.submit(_post, tight.url, slow, "image/png") for _ in range(2)]
        deadline = time.time() + 20
        while _metric(tight.url, "vpr_localize_queued") < 1:
            assert time.time() < deadline and not all(f.done() for f in busy)
            time.sleep(0.01)
        head = HEAD.replace(b"image/jpeg", b"image/png") % len(slow)
        with socket.create_connection(_host_port(tight.url)) as sock:
            sock.sendall(head + slow[:100_000])  # the rest is not sent yet
            answer = _read_response(sock, timeout=10)
            assert answer.startswith(b"HTTP/1.1 503 ") and b"retry-after: " in answer.lower()
            sock.sendall(slow[100_000:])
            sock.sendall(b"GET /health HTTP/1.1\r\nHost: test\r\n\r\n")
            health, _ = _read_all(sock, timeout=3)
        assert b"HTTP/1.1 200 " in health
        assert sorted(f.result().status_code for f in busy) == [200, 200]


def test_a_server_starts_by_clearing_what_a_crashed_rebuild_left(
    api_map_dir: Any, tmp_path: Any
) -> None:
    import shutil

    from app.settings import Settings
    from tests.api.conftest import serve

    map_dir = tmp_path / "map"
    shutil.copytree(api_map_dir, map_dir)
    base = json.loads((map_dir / "manifest.json").read_text())["base"]
    shutil.copytree(map_dir / base, map_dir / ".building-0123456789ab")  # a staged rebuild
    shutil.copytree(map_dir / base, map_dir / "gen-000077")  # an old base never cleared
    with serve(Settings(map=map_dir)) as url:
        assert httpx.get(f"{url}/ready").status_code == 200
        left = sorted(p.name for p in map_dir.iterdir() if p.name.startswith((".b", "gen-")))
        assert left == [base]
