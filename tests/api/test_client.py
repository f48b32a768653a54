"""The command-line clients against the live server."""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path
from typing import Any

import pytest

from app.client import cmd_localize, cmd_replay


def test_client_localize_prints_the_answer(live: Any, capsys: pytest.CaptureFixture) -> None:
    args = argparse.Namespace(image=live.photo(9), url=live.url, k=2, backend="surf")
    assert cmd_localize(args) == 0
    body = json.loads(capsys.readouterr().out)
    assert body["localized"] and body["matches"][0]["name"] == "0009.png"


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
