"""A map built on a Ray cluster (a head and a worker node started here, on loopback) is the
map a local build writes, byte for byte, even when the worker node is lost mid-build."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from app.describe.config import preset_config
from app.maps.build import build_map
from app.maps.importers import load_source
from app.maps.model import MapSource

RAY = str(Path(sys.executable).with_name("ray"))
NODE = ["--num-cpus=1", "--object-store-memory=100000000", "--disable-usage-stats", "--block"]


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _start(args: list[str]) -> subprocess.Popen[bytes]:
    """One node, ``ray start --block``: it runs until this process ends it (SIGTERM stops
    the node's own processes with it)."""
    return subprocess.Popen([RAY if os.path.exists(RAY) else "ray", "start", *args, *NODE],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)  # fmt: skip


def _wait_cpus(address: str, cpus: int, timeout: float = 300.0) -> None:
    import ray

    deadline = time.time() + timeout
    while time.time() < deadline:
        try:
            ray.init(address=address, logging_level="ERROR", log_to_driver=False)
            try:
                if ray.cluster_resources().get("CPU", 0) >= cpus:
                    return
            finally:
                ray.shutdown()
        except (ConnectionError, RuntimeError):
            pass
        time.sleep(2.0)
    raise AssertionError(f"the Ray cluster at {address} did not offer {cpus} CPUs in time")


@pytest.fixture(scope="module")
def cluster() -> Iterator[dict]:
    """A head node and a worker node on loopback, one CPU each (no token: nothing but this
    machine reaches it)."""
    saved = os.environ.get("RAY_AUTH_MODE")
    os.environ["RAY_AUTH_MODE"] = "disabled"
    port = _free_port()
    address = f"127.0.0.1:{port}"
    head = _start(["--head", f"--port={port}", "--node-ip-address=127.0.0.1",
                   "--include-dashboard=false"])  # fmt: skip
    nodes = {"head": head}
    try:
        _wait_cpus(address, 1)
        nodes["worker"] = _start([f"--address={address}", "--node-ip-address=127.0.0.1"])
        _wait_cpus(address, 2)
        yield {"address": address, "nodes": nodes}
    finally:
        for p in reversed(list(nodes.values())):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(timeout=60)
                except subprocess.TimeoutExpired:
                    p.kill()
        if saved is None:
            os.environ.pop("RAY_AUTH_MODE", None)
        else:
            os.environ["RAY_AUTH_MODE"] = saved


def _files(snap) -> dict:
    return {rel: e["crc32"] for rel, e in snap.manifest["files"].items()}


def test_a_ray_build_is_the_local_build_even_with_a_worker_lost(
    cluster: dict, small_scene_dir: Path, tmp_path: Path
) -> None:
    src = load_source(small_scene_dir)
    source = MapSource(images=src.images[:12], name="ray")
    cfg = preset_config("robust")
    local = build_map(source, tmp_path / "local", cfg, workers=1)
    seen: list[tuple[int, int]] = []
    on_ray = build_map(source, tmp_path / "ray", cfg, ray_address=cluster["address"],
                       progress=lambda done, total: seen.append((done, total)))  # fmt: skip
    assert _files(on_ray) == _files(local)
    assert seen[-1] == (12, 12) and [d for d, _ in seen] == list(range(1, 13))
    # the worker node is lost once a few photos are done: its photos run again on the head
    worker = cluster["nodes"]["worker"]

    def lose_worker(done: int, total: int) -> None:
        if done == 2 and worker.poll() is None:
            worker.send_signal(signal.SIGTERM)

    shutil.rmtree(tmp_path / "ray")
    again = build_map(source, tmp_path / "ray", cfg, ray_address=cluster["address"],
                      progress=lose_worker)  # fmt: skip
    assert worker.poll() is not None or worker.wait(timeout=60) is not None
    assert _files(again) == _files(local)


def test_features_from_the_cluster_are_the_builders_own(
    cluster: dict, small_scene_dir: Path
) -> None:
    """Ray returns numpy arrays as read-only views of its object store: they kept the result
    pinned there while the build held it, and once the build's connection ended the store
    reused that memory, so features held from one build changed under the next one's (on
    day_left photos 9-26 of 40). The features handed back are copies and stay equal to a
    local extraction's after another build on the same cluster."""
    from app.describe.extract import describe_file
    from app.describe.ray_pool import extract_on_ray

    cfg = preset_config("robust")
    images = load_source(small_scene_dir).images
    paths = [im.path for im in images[:4]]
    got = extract_on_ray(paths, cfg, cluster["address"])
    extract_on_ray([im.path for im in images[4:10]], cfg, cluster["address"])
    for path, f in zip(paths, got, strict=True):
        want = describe_file(Path(path), cfg)
        for name, arr in f.arrays().items():
            assert arr.flags.writeable and arr.flags.owndata, name
            assert arr.tobytes() == want.arrays()[name].tobytes(), name
