"""Two worker processes, one session: its frames reach the same track, whoever serves them.

A real ``python -m app serve --workers 2`` on loopback; every frame comes on a new
connection, so the kernel hands them to either worker. Which worker served what is read
from each worker's own /metrics (per-process request counters).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import pytest

import app
from tests.api.conftest import free_port, jpeg_of, scene_photo

ROOT = Path(app.__file__).resolve().parent.parent
LOCALIZE = re.compile(r'vpr_requests_total\{method="POST",route="/localize",status="200"\} (\S+)')


@pytest.fixture(scope="module")
def two_workers(api_map_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    port = free_port()
    env = {**os.environ, "PYTHONPATH": str(ROOT), "VPR_LOG_LEVEL": "warning"}
    env.pop("VPR_SESSION_DIR", None)
    log = open(tmp_path_factory.mktemp("workers") / "serve.log", "w")  # noqa: SIM115
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "app",
            "serve",
            "--map",
            str(api_map_dir),
            "--port",
            str(port),
            "--workers",
            "2",
        ],
        cwd=ROOT,
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        deadline, ready = time.time() + 120, 0
        while time.time() < deadline and ready < 6:  # both workers loaded, most likely
            try:
                ready = ready + 1 if httpx.get(f"{url}/ready", timeout=2).status_code == 200 else 0
            except httpx.HTTPError:
                ready = 0
            time.sleep(0.1)
        assert ready >= 6, "the 2-worker server did not become ready"
        yield url
    finally:
        proc.terminate()
        proc.wait(30)
        log.close()


def _post(url: str, data: bytes, sid: str) -> dict:
    for _ in range(20):  # a worker still loading its map answers 503 with Retry-After
        with httpx.Client(base_url=url, timeout=60) as c:  # a new connection per frame
            r = c.post(
                "/localize",
                content=data,
                params={"session": sid},
                headers={"content-type": "image/jpeg"},
            )
        if r.status_code != 503:
            assert r.status_code == 200, r.text
            return r.json()
        time.sleep(0.5)
    raise AssertionError("server kept answering 503")


def test_frames_of_a_session_reach_one_track_across_workers(
    two_workers: str, small_scene_dir: Path
) -> None:
    frames = {
        sid: [jpeg_of(scene_photo(small_scene_dir, s)) for s in range(start, start + 8)]
        for sid, start in (("left", 11), ("right", 41))
    }

    def run(sid: str) -> list[int]:
        return [_post(two_workers, data, sid)["track"]["frames"] for data in frames[sid]]

    with ThreadPoolExecutor(2) as pool:
        counts = dict(zip(frames, pool.map(run, frames), strict=True))
    for sid, seen in counts.items():
        assert seen == list(range(1, 9)), (sid, seen)  # no frame lost to the other worker
        info = httpx.get(f"{two_workers}/sessions/{sid}", timeout=10).json()
        assert info["frames"] == 8 and info["belief"]["track"]["localized"]
    # both workers served frames: a worker's own count of localize answers is neither 0
    # nor all 16 (one sample suffices; a busy /metrics may be the other worker's)
    text = httpx.get(f"{two_workers}/metrics", timeout=10).text
    m = LOCALIZE.search(text)
    served = float(m.group(1)) if m else 0.0
    assert 0 < served < 16, served
