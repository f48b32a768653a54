"""Several worker processes on one map: each serves the latest acknowledged generation
within a second of an admin write made through any of them (a real `python -m app serve
--workers 2` on loopback, configured through VPR_* variables)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.api.conftest import TOKEN, free_port

ROOT = Path(__file__).resolve().parents[2]
WORKERS = 2


def ask_each_worker(url: str, tries: int = 200) -> dict[int, dict[str, Any]]:
    """/ready of every worker: new connections until each of WORKERS pids has answered."""
    seen: dict[int, dict[str, Any]] = {}
    for _ in range(tries):
        r = httpx.get(f"{url}/ready", timeout=10)  # a new connection: any worker accepts it
        if r.status_code == 200:
            seen[r.json()["pid"]] = r.json()
        if len(seen) == WORKERS:
            return seen
    raise AssertionError(f"only workers {sorted(seen)} answered in {tries} requests")


@pytest.fixture()
def workers(api_map_dir: Path, tmp_path: Path) -> Iterator[str]:
    map_dir = tmp_path / "map"
    shutil.copytree(api_map_dir, map_dir)
    port = free_port()
    env = {**os.environ, "PYTHONPATH": str(ROOT), "VPR_MAP": str(map_dir),
           "VPR_WORKERS": str(WORKERS), "VPR_PORT": str(port), "VPR_ADMIN_TOKEN": TOKEN,
           "VPR_LOG_LEVEL": "warning", "VPR_JOBS_DIR": str(tmp_path / "jobs")}  # fmt: skip
    proc = subprocess.Popen([sys.executable, "-m", "app", "serve"], cwd=ROOT, env=env)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.time() + 180
        while True:
            assert proc.poll() is None, "the server exited"
            assert time.time() < deadline, "the workers did not become ready"
            try:
                ask_each_worker(url, tries=20)
                break
            except (httpx.HTTPError, AssertionError):
                time.sleep(0.5)
        yield url
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()


def test_every_worker_serves_an_admin_write_within_a_second(workers: str, live: Any) -> None:
    url = workers
    before = ask_each_worker(url)
    assert len({b["generation"] for b in before.values()}) == 1
    auth = {"Authorization": f"Bearer {TOKEN}"}
    photo = live.photo(live.held_out[0])
    r = httpx.post(f"{url}/admin/references", headers=auth, timeout=60,
                   files={"image": ("late.png", photo.read_bytes(), "image/png")},
                   data={"x": "1", "y": "2", "z": "1.6", "name": "late.png"})  # fmt: skip
    assert r.status_code == 201, r.text
    added, acked = r.json(), time.monotonic()
    time.sleep(max(0.0, 1.0 - (time.monotonic() - acked)))
    for pid, ready in ask_each_worker(url).items():
        assert ready["generation"] == added["generation"], f"worker {pid} is stale"
        assert ready["images"] == next(iter(before.values()))["images"] + 1
    jpeg = live.jpeg(live.held_out[0])
    for _ in range(6):  # new connections: both workers answer some
        best = httpx.post(f"{url}/localize", content=jpeg, timeout=60,
                          headers={"content-type": "image/jpeg"}).json()["matches"][0]  # fmt: skip
        assert best["name"] == "late.png" and best["image_id"] == added["id"]
    r = httpx.delete(f"{url}/admin/references/{added['id']}", headers=auth, timeout=60)
    assert r.status_code == 200
    removed, acked = r.json(), time.monotonic()
    time.sleep(max(0.0, 1.0 - (time.monotonic() - acked)))
    for pid, ready in ask_each_worker(url).items():
        assert ready["generation"] == removed["generation"], f"worker {pid} is stale"
