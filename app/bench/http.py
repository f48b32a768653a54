"""`python -m app bench http`: end-to-end latency and throughput of POST /localize over loopback.

Starts a real server (``python -m app serve``) in a subprocess on a free loopback port unless
``--url`` is given, sends 640x480 (``--keep-size``: their own size) JPEG frames from C
concurrent keep-alive clients, and prints p50/p95/p99 latency, throughput and the error count,
and times the same frames in process. Two ratios come of it, of two different things:
``ratio_p50_to_localize`` is the HTTP answer against the same localization in process (the
same photo at the same working size, the map's preset): what HTTP, decoding and the server
add; ``ratio_p50_to_surf`` is the HTTP answer against the paper's SURF alone on the frame as
sent (Hessian 400, with orientation, at the photo's own size, as OpenCV's SURF would run): a
budget, the whole answer against the extraction the paper would pay, not an overhead.
On a shared machine the load drifts within seconds, so the run is split into ``--rounds``
rounds, each timing the frames in process and then sending its share of the requests: the
ratio compares figures taken side by side. The server's own ``timing_ms`` (features,
search) are reported too.
"""

from __future__ import annotations

import argparse
import os
import threading
import time
from pathlib import Path

import httpx
import numpy as np

from app.bench.harness import (
    add_json_argument,
    bench_map,
    free_port,
    load_frames,
    percentiles_ms,
    start_server,
    wait_ready,
    write_figures,
)

_TIMINGS = ("decode", "features", "search", "total")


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
        # decoded and reduced as the server does (VPR_MAX_SIDE)
        self.grays = [decode_image(f, 10**9, Settings().max_side) for f in frames]
        localize(self.ref_map, self.grays[0])  # warm-up (index pages, numba compile)
        self.surf_ms: list[float] = []
        self.localize_ms: list[float] = []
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
            t0 = time.perf_counter()
            timings = localize(self.ref_map, g).timings
            self.localize_ms.append((time.perf_counter() - t0) * 1e3)
            self.search_ms.append(timings.search_ms)
            self.knn_ms.append(timings.knn_ms)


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
    add_json_argument(parser)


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
    pct = percentiles_ms(lat)
    knn_ms = float(np.median(runner.knn_ms))
    localize_ms = float(np.median(runner.localize_ms))
    fig = {
        "map": str(map_dir),
        "frames": len(frames),
        "frame_size": "own-size" if args.keep_size else "640x480",
        "concurrency": args.concurrency,
        "requests": len(lat) + errors,
        "errors": errors,
        "wall_s": wall,
        "throughput_per_s": len(lat) / wall if wall > 0 else None,
        "latency_ms": pct,
        "in_process_ms": {
            "surf": surf_ms,
            "search": search_ms,
            "knn": knn_ms,
            "localize": localize_ms,
        },
        "server_ms": (
            dict(zip(_TIMINGS, np.median(np.asarray(served), axis=0).tolist(), strict=True))
            if served
            else None
        ),
        "ratio_p50_to_surf": pct["p50"] / surf_ms if pct["p50"] is not None else None,
        "ratio_p50_to_localize": pct["p50"] / localize_ms if pct["p50"] is not None else None,
    }
    _print(fig)
    write_figures(args.json, fig)
    return 0 if errors == 0 else 1


def _print(fig: dict) -> None:
    pct, local = fig["latency_ms"], fig["in_process_ms"]
    nan = float("nan")
    print(
        f"map {fig['map']}  frames {fig['frames']} x {fig['frame_size']} JPEG  "
        f"concurrency {fig['concurrency']}"
    )
    print(
        f"requests {fig['requests']}  errors {fig['errors']}  wall {fig['wall_s']:.1f} s  "
        f"throughput {fig['throughput_per_s'] or 0.0:.2f} /s"
    )
    print(
        f"latency ms  p50 {pct['p50'] or nan:.1f}  p95 {pct['p95'] or nan:.1f}  "
        f"p99 {pct['p99'] or nan:.1f}"
    )
    print(
        f"in-process  localize {local['localize']:.1f} ms  search {local['search']:.1f} ms, of "
        f"which k-NN {local['knn']:.1f} ms; the paper's SURF alone {local['surf']:.1f} ms "
        "(medians)"
    )
    if fig["server_ms"]:
        t = fig["server_ms"]
        print(
            f"server      decode {t['decode']:.1f}  SURF {t['features']:.1f}  search "
            f"{t['search']:.1f}  total {t['total']:.1f} ms (medians of timing_ms)"
        )
    print(
        f"ratio p50 / in-process localize = {fig['ratio_p50_to_localize'] or nan:.2f}  "
        "(what HTTP and the server add to the same work)"
    )
    print(
        f"ratio p50 / the paper's SURF alone = {fig['ratio_p50_to_surf'] or nan:.2f}  "
        "(a budget: the whole answer against SURF at the photo's own size, Hessian 400)"
    )
