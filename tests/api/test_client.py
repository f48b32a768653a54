"""The command-line clients against the live server."""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path
from typing import Any

import cv2
import httpx
import pytest

from app.client import cmd_localize, cmd_replay, content_type


def test_client_localize_prints_the_answer(live: Any, capsys: pytest.CaptureFixture) -> None:
    args = argparse.Namespace(image=live.photo(9), url=live.url, k=2, backend="surf")
    assert cmd_localize(args) == 0
    body = json.loads(capsys.readouterr().out)
    assert body["localized"] and body["matches"][0]["name"] == "0009.png"


def _encoded(photo: Path, ext: str) -> bytes:
    ok, buf = cv2.imencode(ext, cv2.imread(str(photo)))
    assert ok
    return buf.tobytes()


# (encoding, the file's name): the name misleads or says nothing; the bytes tell
NAMED = [(".webp", "frame.webp"), (".webp", "frame"), (".jpg", "frame.png"), (".png", "frame"),
         (".tiff", "frame.bin"), (".bmp", "frame"), (".ppm", "frame")]  # fmt: skip


@pytest.mark.parametrize(("ext", "name"), NAMED)
def test_client_localize_sends_the_type_its_bytes_show(
    live: Any, tmp_path: Path, capsys: pytest.CaptureFixture, ext: str, name: str
) -> None:
    path = tmp_path / name
    path.write_bytes(_encoded(live.photo(9), ext))
    args = argparse.Namespace(image=path, url=live.url, k=2, backend="surf")
    assert cmd_localize(args) == 0, capsys.readouterr()
    body = json.loads(capsys.readouterr().out)
    assert body["matches"][0]["name"] == "0009.png"
    assert content_type(path) == {".webp": "image/webp", ".jpg": "image/jpeg", ".png": "image/png",
                                  ".tiff": "image/tiff", ".bmp": "image/bmp",
                                  ".ppm": "image/x-portable-anymap"}[ext]  # fmt: skip


def test_client_localize_refuses_what_is_no_photo(
    live: Any, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    path = tmp_path / "notes"
    path.write_text("not a photo at all")
    args = argparse.Namespace(image=path, url=live.url, k=2, backend="surf")
    assert cmd_localize(args) == 2
    assert "not a photo the server reads (JPEG, PNG, WebP, TIFF" in capsys.readouterr().err


def test_the_servers_415_says_what_it_accepts(live: Any) -> None:
    r = httpx.post(f"{live.url}/localize", content=_encoded(live.photo(9), ".webp"),
                   headers={"content-type": "application/octet-stream"}, timeout=60)  # fmt: skip
    assert r.status_code == 415
    detail = r.json()["detail"]
    assert "'application/octet-stream' is not accepted" in detail
    assert "JPEG, PNG, WebP, TIFF, BMP, GIF or PPM" in detail and "image/webp" in detail
    assert "multipart/form-data field 'image'" in detail


def test_client_replay_keeps_pace_and_summarises(
    live: Any, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    for seq in (20, 21, 22):
        shutil.copy(live.photo(seq), tmp_path / f"frame-{seq}.png")
    (tmp_path / "notes.txt").write_text("not a frame")
    args = argparse.Namespace(folder=tmp_path, hz=20.0, url=live.url, k=4, limit=None)
    assert cmd_replay(args) == 0
    out = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in out[:3]] == ["frame-20.png", "frame-21.png", "frame-22.png"]
    assert all("x=" in line for line in out[:3])
    assert out[3].startswith("frames 3  localized 3/3 (100.0%)  errors 0")
    assert out[4].startswith("latency ms  p50")


def test_client_unreachable_server(live: Any, capsys: pytest.CaptureFixture) -> None:
    args = argparse.Namespace(image=live.photo(9), url="http://127.0.0.1:9", k=2, backend="surf")
    assert cmd_localize(args) == 1
    assert "cannot reach" in capsys.readouterr().err
