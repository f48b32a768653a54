"""A real uvicorn server on loopback, serving a small-scene map with a few photos held out."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import httpx
import pytest
import uvicorn
from pydantic import SecretStr

from app.api.app import create_app
from app.api.serve import uvicorn_options
from app.settings import Settings

TOKEN = "test-admin-token-1234"
HELD_OUT = (10, 25, 40)  # sequence numbers of photos left out of the served map
MAX_UPLOAD_MB = 0.25
MAX_PIXELS = 4_000_000


@dataclass(frozen=True)
class Live:
    """The running server and what tests need to know about it."""

    url: str
    map_dir: Path
    scene_dir: Path
    settings: Settings
    token: str = TOKEN
    held_out: tuple[int, ...] = HELD_OUT

    def photo(self, sequence: int) -> Path:
        return scene_photo(self.scene_dir, sequence)

    def jpeg(self, sequence: int, quality: int = 92) -> bytes:
        return jpeg_of(self.photo(sequence), quality)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="session")
def api_map_dir(small_scene_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The small scene's map without the HELD_OUT photos (so they can be queried or added)."""
    from app.localize.prepare import prepare_map
    from app.maps.importers import load_source
    from app.maps.model import MapSource

    src = load_source(small_scene_dir)
    kept = tuple(im for im in src.images if im.sequence not in HELD_OUT)
    assert len(kept) == len(src.images) - len(HELD_OUT)
    out = tmp_path_factory.mktemp("api-map") / "map"
    prepare_map(MapSource(images=kept, name="api-small"), out)
    return out


@pytest.fixture(scope="session")
def robust_map_dir(small_scene_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The API map's photos built with the ``robust`` preset at a 640 px working width
    (upright SURF; the 320x240 photos and queries are enlarged to it), as maps of photos
    without full cameras are."""
    import dataclasses

    from app.describe.config import preset_config
    from app.localize.prepare import prepare_map
    from app.maps.importers import load_source
    from app.maps.model import MapSource

    src = load_source(small_scene_dir)
    kept = tuple(im for im in src.images if im.sequence not in HELD_OUT)
    out = tmp_path_factory.mktemp("robust-map") / "map"
    config = dataclasses.replace(preset_config("robust"), working_width=640)
    prepare_map(MapSource(images=kept, name="api-robust"), out, config=config)
    return out


@pytest.fixture(scope="session")
def robust(robust_map_dir: Path, small_scene_dir: Path, tmp_path_factory: pytest.TempPathFactory
           ) -> Iterator[Live]:  # fmt: skip
    """A server on ``robust_map_dir`` (admin token set; its map is not written to)."""
    settings = Settings(
        map=robust_map_dir,
        admin_token=SecretStr(TOKEN),
        jobs_dir=tmp_path_factory.mktemp("robust-jobs"),
    )
    with serve(settings) as url:
        yield Live(url, robust_map_dir, small_scene_dir, settings)


def scene_photo(scene_dir: Path, sequence: int) -> Path:
    return scene_dir / "images" / f"{sequence:04d}.png"


def jpeg_of(path: Path, quality: int = 92) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.imread(str(path)), [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return buf.tobytes()


@contextmanager
def serve(
    settings: Settings, wait_ready: bool = True, app: Any = None, lifespan: str = "on"
) -> Iterator[str]:
    """A real uvicorn server of ``app`` (default ``create_app(settings)``) on a free loopback
    port; its URL. ``lifespan="off"``: the app's startup (the map's loader) never runs."""
    port = free_port()
    config = uvicorn.Config(
        app if app is not None else create_app(settings),
        host="127.0.0.1",
        port=port,
        log_level="warning",
        lifespan=lifespan,
        **uvicorn_options(),
    )
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, name="test-server", daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{port}"
    deadline = time.time() + 120
    while time.time() < deadline:
        try:
            r = httpx.get(f"{url}/ready", timeout=2)
            if r.status_code == 200 or (not wait_ready and r.status_code == 503):
                break
        except httpx.HTTPError:
            pass
        time.sleep(0.05)
    else:
        server.should_exit = True
        pytest.fail("test server did not become ready")
    try:
        yield url
    finally:
        server.should_exit = True
        thread.join(timeout=30)


@pytest.fixture(scope="session")
def live(
    api_map_dir: Path, small_scene_dir: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Live]:
    settings = Settings(
        map=api_map_dir,
        admin_token=SecretStr(TOKEN),
        max_upload_mb=MAX_UPLOAD_MB,
        max_pixels=MAX_PIXELS,
        jobs_dir=tmp_path_factory.mktemp("jobs"),
    )
    with serve(settings) as url:
        yield Live(url, api_map_dir, small_scene_dir, settings)


@pytest.fixture()
def client(live: Live) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=live.url, timeout=60) as c:
        yield c


@pytest.fixture()
def admin(live: Live) -> Iterator[httpx.Client]:
    headers = {"Authorization": f"Bearer {TOKEN}"}
    with httpx.Client(base_url=live.url, timeout=60, headers=headers) as c:
        yield c


TIGHT_SIDE = 320  # the small scene's photos are 320x240: untouched at this working size


@pytest.fixture(scope="session")
def tight(
    api_map_dir: Path, small_scene_dir: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Live]:
    """A server with small limits: one localize at work and one waiting, 1 s read
    deadlines, a 320 px working size, 25 MP images and 4 MiB bodies accepted."""
    settings = Settings(
        map=api_map_dir,
        max_upload_mb=4,
        max_pixels=25_000_000,
        max_inflight=1,
        max_queue=1,
        read_timeout_s=1.0,
        max_side=TIGHT_SIDE,
        jobs_dir=tmp_path_factory.mktemp("tight-jobs"),
    )
    with serve(settings) as url:
        yield Live(url, api_map_dir, small_scene_dir, settings)


@pytest.fixture()
def private(api_map_dir: Path, small_scene_dir: Path, tmp_path: Path) -> Iterator[Live]:
    """A server with admin on a private copy of the API map (for tests that rebuild it)."""
    import shutil

    map_dir = tmp_path / "map"
    shutil.copytree(api_map_dir, map_dir)
    settings = Settings(map=map_dir, admin_token=SecretStr(TOKEN), jobs_dir=tmp_path / "jobs")
    with serve(settings) as url:
        yield Live(url, map_dir, small_scene_dir, settings)


@contextmanager
def serve_process(map_dir: Path, env: dict[str, str] | None = None) -> Iterator[tuple[str, Any]]:
    """``python -m app serve`` of this checkout in a process of its own (a server that may
    be killed, or whose memory is measured), on a free loopback port: (URL, the process)."""
    from app.bench.harness import start_server, wait_ready

    port = free_port()
    proc = start_server(map_dir, port, quiet=True, env=env)
    url = f"http://127.0.0.1:{port}"
    try:
        wait_ready(url, proc, timeout=180)
        yield url, proc
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=30)
            except Exception:
                proc.kill()
                proc.wait(timeout=30)


def peak_rss_mb(pid: int) -> float:
    """The kernel's high-water mark of a process's resident memory (VmHWM), MB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    raise AssertionError(f"no VmHWM for process {pid}")


@contextmanager
def tmpfs(folder: Path, size: str) -> Iterator[Path]:
    """A real file system of ``size`` (e.g. "24m") mounted at ``folder``: a disk that fills."""
    import subprocess

    folder.mkdir(parents=True, exist_ok=True)
    subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)],
                   check=True)  # fmt: skip
    try:
        yield folder
    finally:
        subprocess.run(["umount", "-l", str(folder)], check=True)


def fill_disk(path: Path) -> None:
    """Write the file ``path`` until its file system has no byte left."""
    import contextlib
    import os

    fd = os.open(path, os.O_WRONLY | os.O_CREAT)
    try:
        for size in (1 << 16, 4096, 512, 1):
            with contextlib.suppress(OSError):
                while True:
                    os.write(fd, b"\0" * size)
    finally:
        os.close(fd)
