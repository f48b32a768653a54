"""Decoding at working size: what is reduced, how, and how intrinsics follow the pixels."""

from __future__ import annotations

import io
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from app.api.uploads import decode_cost, decode_photo, read_header, working_size
from app.errors import ImageTooLarge, InvalidImage
from app.maps.cameras import scale_intrinsics

GRAF = Path(__file__).resolve().parents[1] / "data" / "surf-reference" / "images" / "graf1.png"


def _encode(img: np.ndarray, ext: str) -> bytes:
    ok, buf = cv2.imencode(ext, img, [cv2.IMWRITE_JPEG_QUALITY, 95] if ext == ".jpg" else [])
    assert ok
    return buf.tobytes()


@pytest.fixture(scope="module")
def big_photo() -> np.ndarray:
    """graf1 (800x640) enlarged to 4000x3200, BGR."""
    return cv2.resize(cv2.imread(str(GRAF)), (4000, 3200), interpolation=cv2.INTER_CUBIC)


def test_working_size_keeps_small_photos_and_the_aspect_of_big_ones() -> None:
    assert working_size(640, 480, 1600) == (640, 480)
    assert working_size(1600, 900, 1600) == (1600, 900)
    assert working_size(6000, 4000, 1600) == (1600, 1067)
    assert working_size(3000, 6000, 1600) == (800, 1600)
    assert working_size(20000, 1, 1600) == (1600, 1)
    assert working_size(6000, 4000, None) == (6000, 4000)


@pytest.mark.parametrize("ext", [".jpg", ".png"])
def test_big_photo_is_reduced_like_a_full_decode_by_area(big_photo: np.ndarray, ext: str) -> None:
    data = _encode(big_photo, ext)
    photo = decode_photo(data, 10**8, max_side=1000)
    assert photo.gray.shape == (800, 1000) and photo.gray.dtype == np.uint8
    assert photo.scale == (0.25, 0.25) and photo.reduced
    full = cv2.cvtColor(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR),
                        cv2.COLOR_BGR2GRAY)  # fmt: skip
    want = cv2.resize(full, (1000, 800), interpolation=cv2.INTER_AREA)
    diff = np.abs(photo.gray.astype(np.int16) - want.astype(np.int16))
    assert diff.mean() < 1.5 and np.percentile(diff, 99) < 8


def test_small_photo_is_untouched() -> None:
    img = cv2.imread(str(GRAF))
    photo = decode_photo(_encode(img, ".png"), 10**8, max_side=1600)
    assert not photo.reduced and photo.scale == (1.0, 1.0)
    np.testing.assert_array_equal(photo.gray, cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))


@pytest.mark.parametrize("ext", [".png", ".jpg"])
def test_intrinsics_follow_the_reduction(ext: str) -> None:
    """A bright square centred on a known pixel lands where scale_intrinsics maps it."""
    w, h, u, v = 4000, 3000, 1234.0, 2101.0
    img = np.full((h, w), 40, np.uint8)
    img[int(v) - 6 : int(v) + 7, int(u) - 6 : int(u) + 7] = 250
    photo = decode_photo(_encode(img, ext), 10**8, max_side=1000)
    small = photo.gray.astype(np.float64) - 40
    small[small < 0] = 0
    ys, xs = np.mgrid[: small.shape[0], : small.shape[1]]
    found = (float((xs * small).sum() / small.sum()), float((ys * small).sum() / small.sum()))
    _, _, cu, cv = scale_intrinsics(np.array([1000.0, 1000.0, u, v]), photo.scale)
    assert found == pytest.approx((cu, cv), abs=0.15 if ext == ".png" else 0.35)
    fx, fy, _, _ = scale_intrinsics(np.array([1000.0, 1100.0, u, v]), photo.scale)
    assert (fx, fy) == pytest.approx((250.0, 275.0))


def test_one_bit_png_is_decoded_at_eight_bits_and_reduced() -> None:
    buf = io.BytesIO()
    img = Image.new("1", (5000, 5000))
    img.paste(1, (0, 0, 2500, 5000))
    img.save(buf, format="PNG")
    header = read_header(buf.getvalue(), 25_000_000)
    assert (header.format, header.width, header.height) == ("PNG", 5000, 5000)
    photo = decode_photo(buf.getvalue(), 25_000_000, max_side=500)
    assert photo.gray.shape == (500, 500)
    assert photo.gray[:, :240].min() == 255 and photo.gray[:, 260:].max() == 0
    # whole-decoded formats cost their full pixels too, JPEG only its working size
    assert decode_cost(header, 500) > 25_000_000 // 4
    with pytest.raises(ImageTooLarge, match="VPR_MAX_PIXELS"):
        read_header(buf.getvalue(), 24_999_999)


def test_sixteen_bit_png_follows_the_dtype_rule() -> None:
    ramp = np.tile(np.linspace(0, 65535, 256), (64, 1)).astype(np.uint16)
    photo = decode_photo(_encode(ramp, ".png"), 10**8, max_side=128)
    assert photo.gray.shape == (32, 128) and photo.gray.dtype == np.uint8
    assert photo.gray[:, 0].max() < 5 and photo.gray[:, -1].min() > 240


def test_jpeg_with_thousands_of_scans_is_refused_before_decoding() -> None:
    data = _encode(cv2.imread(str(GRAF)), ".jpg")
    assert decode_photo(data, 10**8).gray.shape == (640, 800)
    crafted = data + b"\xff\xda\x00\x08\x01\x01\x00\x00\x3f\x00" * 2000  # scan headers
    with pytest.raises(InvalidImage, match="JPEG has 2001 scans"):
        read_header(crafted, 10**8)


@pytest.mark.parametrize("fmt", ["JPEG", "PNG", "TIFF", "BMP", "GIF"])
def test_a_truncated_photo_is_said_to_be_so_once(fmt: str) -> None:
    buf = io.BytesIO()
    Image.open(GRAF).save(buf, fmt)
    data = buf.getvalue()
    with pytest.raises(InvalidImage) as err:
        decode_photo(data[: len(data) * 2 // 3], 10**8)
    assert str(err.value) == (
        f"{fmt} image is truncated: the file ends before its picture does; send the whole file"
    )


def test_what_is_no_photo_is_told_the_formats_that_work() -> None:
    for data in (b"hello, this is text" * 20, b"RIFF\x00\x00\x00\x00WEBPVP8 "):
        with pytest.raises(InvalidImage, match=r"send a JPEG, PNG, WebP, TIFF, BMP, GIF or PPM"):
            decode_photo(data, 10**8)
    # those formats do decode, to the same grey levels
    img = cv2.imread(str(GRAF))
    grey = decode_photo(_encode(img, ".png"), 10**8).gray
    for ext in (".webp", ".tiff", ".bmp", ".ppm"):
        params = [cv2.IMWRITE_WEBP_QUALITY, 101] if ext == ".webp" else []
        ok, buf = cv2.imencode(ext, img, params)
        assert ok
        np.testing.assert_array_equal(decode_photo(buf.tobytes(), 10**8).gray, grey)


def test_a_multipart_photo_leaves_no_spooled_file_open() -> None:
    """The multipart form /localize parses itself is closed once its photo is read: an
    upload past starlette's 1 MB spool is a temporary file on disk, held until then."""
    import asyncio

    import httpx
    from starlette.requests import Request

    from app.api.uploads import read_image_bytes

    photo = bytes(range(256)) * (6 * 1024)  # 1.5 MB
    built = httpx.Request("POST", "http://h/localize", files={"image": ("a.jpg", photo)})
    body = built.read()
    scope = {
        "type": "http", "method": "POST", "path": "/localize", "query_string": b"",
        "headers": [(k.lower(), v) for k, v in built.headers.raw],
    }  # fmt: skip
    sent = [{"type": "http.request", "body": body, "more_body": False}]

    async def receive() -> dict[str, object]:
        return sent.pop(0) if sent else {"type": "http.disconnect"}

    request = Request(scope, receive)
    assert asyncio.run(read_image_bytes(request)) == photo
    upload = request._form["image"] if request._form is not None else None
    assert upload is not None and upload.file.closed
