"""Robot sessions when their store fails, and tracks across map changes; real servers on
loopback with real session files (locked by another process, on a full file system,
immutable, deleted, damaged)."""

from __future__ import annotations

import contextlib
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from pydantic import SecretStr

from app.settings import Settings
from tests.api.conftest import TOKEN, Live, fill_disk, serve, serve_process, tmpfs


def _frame(url: str, data: bytes, session: str = "robot-1") -> dict[str, Any]:
    r = httpx.post(f"{url}/localize", content=data, headers={"content-type": "image/jpeg"},
                   params={"session": session}, timeout=60)  # fmt: skip
    assert r.status_code == 200, r.text
    body: dict[str, Any] = r.json()
    return body


def _no_track(body: dict[str, Any], *words: str) -> None:
    assert body["track"] is None, body["track"]
    assert body["localized"] is True  # the photo's own answer stands
    reason = body["track_reason"]
    assert reason and "session store" in reason, reason
    assert all(w in reason for w in words), reason


@contextlib.contextmanager
def _sessions_server(live: Live, session_dir: Path) -> Iterator[str]:
    settings = live.settings.model_copy(update={"session_dir": session_dir})
    with serve(settings) as url:
        yield url


@contextlib.contextmanager
def _immutable(*paths: Path) -> Iterator[None]:
    """``chattr +i``: not even root may write the files (root ignores permission bits)."""
    subprocess.run(["chattr", "+i", *map(str, paths)], check=True)
    try:
        yield
    finally:
        subprocess.run(["chattr", "-i", *map(str, paths)], check=True)


# -- case 3: a failing store costs the frame its track, never the answer ---------------------
def test_store_locked_by_another_process(live: Live, tmp_path: Path) -> None:
    data = live.jpeg(live.held_out[0])
    with _sessions_server(live, tmp_path) as url:
        assert _frame(url, data)["track"]["frames"] == 1
        hold = (
            "import sqlite3, sys, time; db = sqlite3.connect(sys.argv[1], isolation_level=None);"
            " db.execute('BEGIN EXCLUSIVE'); print('locked', flush=True); time.sleep(60)"
        )
        locker = subprocess.Popen(
            [sys.executable, "-c", hold, str(tmp_path / "sessions.sqlite")],
            stdout=subprocess.PIPE,
        )
        try:
            assert locker.stdout is not None and locker.stdout.readline() == b"locked\n"
            t0 = time.perf_counter()
            _no_track(_frame(url, data), "locked")
            assert time.perf_counter() - t0 < 5  # not 10 s of waiting for the lock
            r = httpx.get(f"{url}/sessions/robot-1")
            assert r.status_code == 503 and r.headers["retry-after"], r.text
            assert "session store" in r.json()["detail"]
        finally:
            locker.kill()
            locker.wait()
            locker.stdout.close()
        assert _frame(url, data)["track"]["frames"] == 2  # the same track goes on


def test_store_on_a_full_disk_then_freed(live: Live, tmp_path: Path) -> None:
    data = live.jpeg(live.held_out[0])
    with tmpfs(tmp_path / "small", "256k") as disk, _sessions_server(live, disk) as url:
        assert _frame(url, data)["track"]["frames"] == 1
        fill_disk(disk / "filler")
        for _ in range(3):
            _no_track(_frame(url, data), "full")
        (disk / "filler").unlink()
        assert _frame(url, data)["track"] is not None


def test_store_files_made_immutable_deleted_and_damaged(live: Live, tmp_path: Path) -> None:
    data = live.jpeg(live.held_out[0])
    db = tmp_path / "sessions.sqlite"
    with _sessions_server(live, tmp_path) as url:
        assert _frame(url, data)["track"]["frames"] == 1
        files = sorted(p for p in tmp_path.iterdir() if p.name.startswith("sessions.sqlite"))
        with _immutable(*files):
            _no_track(_frame(url, data))
        assert _frame(url, data)["track"]["frames"] == 2
        for p in tmp_path.glob("sessions.sqlite*"):  # deleted while serving
            p.unlink()
        body = _frame(url, data)
        assert body["track"] is not None and body["track"]["frames"] == 1  # a new store
        assert _frame(url, data)["track"]["frames"] == 2
        db.write_bytes(b"this is not a database" * 100)  # damaged while serving
        # the frame's first read (its session prior) finds the damage and recreates the
        # file on the spot: the frame's track starts over, in the new file
        assert _frame(url, data)["track"]["frames"] == 1
        assert _frame(url, data)["track"]["frames"] == 2
        assert httpx.get(f"{url}/sessions/robot-1").status_code == 200


# -- case 4: the store's files cannot take the server down -----------------------------------
def test_immutable_store_files_do_not_kill_the_server(live: Live, tmp_path: Path) -> None:
    """With WAL, a write to the memory-mapped ``-shm`` of a file made immutable was a SIGBUS:
    the whole server gone on the next session frame."""
    data = live.jpeg(live.held_out[0])
    env = {"VPR_SESSION_DIR": str(tmp_path)}
    with serve_process(live.map_dir, env) as (url, proc):
        assert _frame(url, data)["track"]["frames"] == 1
        files = sorted(p for p in tmp_path.iterdir() if p.name.startswith("sessions.sqlite"))
        assert not (tmp_path / "sessions.sqlite-shm").exists()  # no shared-memory mapping
        with _immutable(*files):
            for _ in range(3):
                _no_track(_frame(url, data))
            assert proc.poll() is None
        assert _frame(url, data)["track"]["frames"] == 2
        assert proc.poll() is None


# -- case 6: a map with no references left ---------------------------------------------------
def test_session_frames_on_a_map_whose_references_were_all_deleted(private: Live) -> None:
    headers = {"Authorization": f"Bearer {TOKEN}"}
    with httpx.Client(base_url=private.url, headers=headers, timeout=60) as admin:
        ids = [i["id"] for i in admin.get("/admin/references", params={"limit": 1000})
               .json()["items"]]  # fmt: skip
        for image_id in ids:
            assert admin.delete(f"/admin/references/{image_id}").status_code == 200
    data = private.jpeg(private.held_out[0])
    for n in range(1, 4):
        body = _frame(private.url, data)
        assert body["localized"] is False and "no reference photos" in body["reason"]
        assert body["track"]["localized"] is False and body["track"]["frames"] == n


# -- case 12: one map change, one restart ----------------------------------------------------
@pytest.fixture()
def rebuilt(api_map_dir: Path, small_scene_dir: Path, tmp_path: Path) -> Iterator[Live]:
    map_dir = tmp_path / "map"
    shutil.copytree(api_map_dir, map_dir)
    settings = Settings(map=map_dir, admin_token=SecretStr(TOKEN), jobs_dir=tmp_path / "jobs")
    with serve(settings) as url:
        yield Live(url, map_dir, small_scene_dir, settings)


def test_a_rebuild_restarts_a_track_once(rebuilt: Live) -> None:
    data = rebuilt.jpeg(rebuilt.held_out[1])
    assert _frame(rebuilt.url, data)["track"]["restarted"] is False
    headers = {"Authorization": f"Bearer {TOKEN}"}
    job = httpx.post(f"{rebuilt.url}/admin/index/rebuild", headers=headers).json()["job_id"]
    answers, generations = [], set()
    while True:
        state = httpx.get(f"{rebuilt.url}/admin/jobs/{job}", headers=headers).json()
        body = _frame(rebuilt.url, data)
        answers.append(body["track"])
        generations.add(body["map"]["generation"])
        if state["state"] not in ("queued", "running"):
            break
    assert state["state"] == "succeeded", state
    answers.append(_frame(rebuilt.url, data)["track"])
    assert len(generations) >= 2  # frames were answered at the swap and after calibration
    restarts = [a for a in answers if a["restarted"]]
    assert len(restarts) == 1, [(a["frames"], a["reason"]) for a in answers]
    assert answers[-1]["frames"] >= 2
