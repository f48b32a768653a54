"""`python -m app bench http`: end-to-end latency and throughput of POST /localize over loopback.

Starts a real server (``python -m app serve``) in a subprocess on a free loopback port unless
``--url`` is given, sends 640x480 (``--keep-size``: their own size) JPEG frames from C
concurrent keep-alive clients, and prints p50/p95/p99 latency, throughput and the error count,
and times the same frames in process (SURF alone with the paper's settings, as OpenCV's SURF
would run, and the search) so the HTTP and search overhead shows as a ratio.
On a shared machine the load drifts within seconds, so the run is split into ``--rounds``
rounds, each timing the frames in process and then sending its share of the requests: the
ratio compares figures taken side by side. The server's own ``timing_ms`` (features,
search) are reported too.
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import httpx
import numpy as np

FRAME_SIZE = (640, 480)
_TIMINGS = ("decode", "features", "search", "total")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def load_frames(folder: Path, n: int, keep_size: bool = False) -> list[bytes]:
    """Up to n JPEG frames (640x480, or their own size with ``keep_size``; quality 90) from
    the images of a folder, evenly spread."""
    paths = sorted(p for p in folder.rglob("*") if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
    if not paths:
        raise SystemExit(f"no images found under {folder}; pass --frames DIR")
    picks = [paths[i] for i in np.linspace(0, len(paths) - 1, min(n, len(paths))).astype(int)]
    frames = []
    for p in picks:
        img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if img is None:
            continue
        if not keep_size:
            img = cv2.resize(img, FRAME_SIZE, interpolation=cv2.INTER_AREA)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
        if ok:
            frames.append(buf.tobytes())
    return frames


def bench_map(map_dir: Path | str | None) -> Path:
    """The map a benchmark runs on: ``map_dir``, or the embedded default map (built first if
    it is missing)."""
    if map_dir is not None:
        return Path(map_dir)
    from app.localize.prepare import ensure_default_map

    return Path(ensure_default_map())


def start_server(
    map_dir: Path | None, port: int, *, workers: int | None = None, quiet: bool = False
) -> subprocess.Popen[bytes]:
    """``python -m app serve`` of this checkout's ``app`` on loopback ``port``.

    The child runs from this checkout's root with it first on ``PYTHONPATH``, so it serves the
    code that started it whichever copy is installed; ``map_dir`` (None: the default map) is
    made absolute for that. ``workers`` sets ``VPR_WORKERS``; ``quiet`` drops its stdout.
    """
    root = str(Path(__file__).resolve().parents[2])
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
    if workers is not None:
        env["VPR_WORKERS"] = str(workers)
    cmd = [sys.executable, "-m", "app", "serve", "--port", str(port), "--log-level", "warning"]
    if map_dir is not None:
        cmd += ["--map", str(Path(map_dir).resolve())]
    out = subprocess.DEVNULL if quiet else None
    return subprocess.Popen(cmd, env=env, cwd=root, stdout=out)


def wait_ready(url: str, proc: subprocess.Popen[bytes] | None, timeout: float = 600.0) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        if proc is not None and proc.poll() is not None:
            raise SystemExit(f"server exited with code {proc.returncode}")
        try:
            if httpx.get(f"{url}/ready", timeout=2.0).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.3)
    raise SystemExit(f"server at {url} not ready after {timeout:.0f} s")


def load_test(
    url: str,
    frames: list[bytes],
    concurrency: int,
    requests: int,
    duration: float | None,
    server_ms: list[tuple[float, ...]] | None = None,
) -> tuple[list[float], int, float]:
    """(latencies ms of successful requests, error count, wall seconds).

    ``server_ms`` collects each answer's ``timing_ms`` (decode, features, search, total).
    """
    lock = threading.Lock()
    counter = {"next": 0}
    latencies: list[float] = []
    errors = [0]
    stop_at = time.perf_counter() + duration if duration else None

    def take() -> int | None:
        with lock:
            i = counter["next"]
            if stop_at is None and i >= requests:
                return None
            if stop_at is not None and time.perf_counter() >= stop_at:
                return None
            counter["next"] = i + 1
            return i

    def worker() -> None:
        with httpx.Client(base_url=url, timeout=60.0) as client:
            while (i := take()) is not None:
                t0 = time.perf_counter()
                try:
                    r = client.post(
                        "/localize", content=frames[i % len(frames)],
                        headers={"content-type": "image/jpeg"},
                    )  # fmt: skip
                    ok = r.status_code == 200
                except httpx.HTTPError:
                    ok = False
                ms = (time.perf_counter() - t0) * 1e3
                timing = r.json().get("timing_ms", {}) if ok else {}
                with lock:
                    if ok:
                        latencies.append(ms)
                        if server_ms is not None and timing:
                            server_ms.append(tuple(float(timing[f]) for f in _TIMINGS))
                    else:
                        errors[0] += 1

    t0 = time.perf_counter()
    threads = [threading.Thread(target=worker) for _ in range(concurrency)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return latencies, errors[0], time.perf_counter() - t0


class InProcess:
    """The frames decoded, and the map opened, in this process; ``time_frames`` times one
    pass of SURF extraction and of the search over all frames."""

    def __init__(self, map_dir: Path, frames: list[bytes]) -> None:
        import faiss

        from app.api.uploads import decode_image
        from app.localize import localize
        from app.maps.store import open_map
        from app.settings import Settings

        # As the server does for a request that runs alone.
        faiss.omp_set_num_threads(Settings().search_threads or os.cpu_count() or 1)
        self.ref_map = open_map(map_dir)
        self.grays = [decode_image(f, 10**9) for f in frames]
        localize(self.ref_map, self.grays[0])  # warm-up (index pages, numba compile)
        self.surf_ms: list[float] = []
        self.search_ms: list[float] = []
        self.knn_ms: list[float] = []

    def time_frames(self) -> None:
        from app.features import SurfConfig, detect_and_describe
        from app.localize import localize

        # the baseline: SURF alone as OpenCV's runs it (the paper's settings: Hessian 400,
        # with orientation, every keypoint) on the frame as sent
        paper = SurfConfig(hessian_threshold=400.0)
        for g in self.grays:
            t0 = time.perf_counter()
            detect_and_describe(g, paper)
            self.surf_ms.append((time.perf_counter() - t0) * 1e3)
            timings = localize(self.ref_map, g).timings
            self.search_ms.append(timings.search_ms)
            self.knn_ms.append(timings.knn_ms)


def in_process(map_dir: Path, frames: list[bytes], repeats: int = 3) -> tuple[float, float]:
    """(median SURF extraction ms, median search ms) of the frames, in this process."""
    runner = InProcess(map_dir, frames)
    for _ in range(repeats):
        runner.time_frames()
    return float(np.median(runner.surf_ms)), float(np.median(runner.search_ms))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--map", type=Path, default=None, help="map dir (default: default map)")
    parser.add_argument("--url", default=None, help="use a running server instead of starting one")
    parser.add_argument("--frames", type=Path, default=None, help="folder of frames to send")
    parser.add_argument("--concurrency", type=int, default=2, help="concurrent clients")
    parser.add_argument("--requests", type=int, default=100, help="requests in all")
    parser.add_argument("--duration", type=float, default=None, help="run S seconds instead")
    parser.add_argument("--n-frames", type=int, default=20, help="distinct frames to cycle")
    parser.add_argument(
        "--keep-size", action="store_true", help="send the frames at their own size, not 640x480"
    )
    parser.add_argument(
        "--rounds", type=int, default=3, help="alternations of in-process timing and requests"
    )


def main(args: argparse.Namespace) -> int:
    map_dir = bench_map(args.map)
    frames_dir = args.frames
    if frames_dir is None:
        from app.maps.store import open_map

        source = open_map(map_dir).meta.get("source")
        frames_dir = Path(source) if source else map_dir
    frames = load_frames(frames_dir, args.n_frames, args.keep_size)
    proc = None
    url = args.url
    if url is None:
        port = free_port()
        url = f"http://127.0.0.1:{port}"
        proc = start_server(map_dir, port)
    try:
        wait_ready(url, proc)
        load_test(url, frames, 1, min(4, len(frames)), None)  # warm-up
        runner = InProcess(map_dir, frames)
        rounds = max(1, args.rounds)
        lat: list[float] = []
        errors, wall = 0, 0.0
        served: list[tuple[float, ...]] = []
        for r in range(rounds):
            runner.time_frames()
            share = args.requests // rounds + (r < args.requests % rounds)
            duration = args.duration / rounds if args.duration else None
            got = load_test(url, frames, args.concurrency, share, duration, served)
            lat, errors, wall = lat + got[0], errors + got[1], wall + got[2]
        surf_ms, search_ms = float(np.median(runner.surf_ms)), float(np.median(runner.search_ms))
    finally:
        if proc is not None:
            proc.terminate()
            proc.wait(timeout=30)
    pct = {q: float(np.percentile(lat, q)) if lat else float("nan") for q in (50, 95, 99)}
    n = len(lat) + errors
    size = "own-size" if args.keep_size else "640x480"
    print(f"map {map_dir}  frames {len(frames)} x {size} JPEG  concurrency {args.concurrency}")
    print(f"requests {n}  errors {errors}  wall {wall:.1f} s  throughput {len(lat) / wall:.2f} /s")
    print(f"latency ms  p50 {pct[50]:.1f}  p95 {pct[95]:.1f}  p99 {pct[99]:.1f}")
    knn_ms = float(np.median(runner.knn_ms))
    print(
        f"in-process  SURF {surf_ms:.1f} ms  search {search_ms:.1f} ms, of which k-NN "
        f"{knn_ms:.1f} ms (medians)"
    )
    if served:
        dec, feat, srch, tot = np.median(np.asarray(served), axis=0)
        print(
            f"server      decode {dec:.1f}  SURF {feat:.1f}  search {srch:.1f}  "
            f"total {tot:.1f} ms (medians of timing_ms)"
        )
    print(f"ratio p50 / in-process SURF = {pct[50] / surf_ms:.2f}")
    return 0 if errors == 0 else 1
