"""`python -m app bench sessions [--map MAPDIR]`: what a robot session costs per frame.

1. Over HTTP (a real server on a free loopback port, this checkout's code, unless ``--url``):
   ``--frames`` photos of the map (evenly spread, in route order) are sent ``--rounds``
   times, each twice in a row, once in a session and once without (which goes first
   alternates by round, so that the shared machine's noise falls on both alike). Printed:
   the medians of both, their difference and the median of the paired differences (noisy:
   a frame is hundreds of ms), and the server's own ``timing_ms.track`` (the session step
   inside the answer, what a session adds to the work) against ``timing_ms.total``.
2. In process, on the same frames' evidence: the filter step alone, and the step through
   the in-memory store (one worker) and through the SQLite store (several workers).
3. Memory per session: the state's arrays, the stored (compressed) SQLite row, and the
   Python heap that ``--sessions`` in-memory sessions hold (tracemalloc).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
import tracemalloc
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from app.bench.harness import add_json_argument, write_figures


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--map", default=None, help="map directory (default: the default map)")
    parser.add_argument("--url", default=None, help="a running server on that map instead")
    parser.add_argument("--frames", type=int, default=30, help="frames sent (default 30)")
    parser.add_argument("--rounds", type=int, default=3, help="passes over them (default 3)")
    parser.add_argument("--sessions", type=int, default=64, help="sessions held (default 64)")
    add_json_argument(parser)


def _http(map_dir: Path, url: str | None, paths: list[Path], rounds: int) -> dict[str, Any]:
    from app.bench.harness import free_port, start_server, wait_ready
    from app.client import content_type

    proc = None
    if url is None:
        port = free_port()
        url = f"http://127.0.0.1:{port}"
        proc = start_server(map_dir, port, workers=1, quiet=True)
    wall: dict[str, list[float]] = {"plain": [], "session": []}
    server: dict[str, list[float]] = {"plain": [], "session": []}
    track_ms: list[float] = []
    try:
        wait_ready(url, proc)
        with httpx.Client(base_url=url, timeout=300.0) as client:

            def send(path: Path, session: str | None) -> None:
                params: dict[str, Any] = {"k": 4}
                if session is not None:
                    params["session"] = session
                t0 = time.perf_counter()
                r = client.post("/localize", params=params, content=path.read_bytes(),
                                headers={"content-type": content_type(path)})  # fmt: skip
                ms = (time.perf_counter() - t0) * 1e3
                r.raise_for_status()
                t = r.json()["timing_ms"]
                kind = "plain" if session is None else "session"
                wall[kind].append(ms)
                server[kind].append(float(t["total"]))
                if session is not None:
                    track_ms.append(float(t["track"]))

            send(paths[0], None)  # warm-up: numba kernels, index pages, the route
            send(paths[0], "bench-warm")
            for kind in wall:
                wall[kind].clear()
                server[kind].clear()
            track_ms.clear()
            for rnd in range(max(1, rounds)):
                for path in paths:
                    first, second = ("bench", None) if rnd % 2 else (None, "bench")
                    send(path, f"{first}-{rnd}" if first else None)
                    send(path, f"{second}-{rnd}" if second else None)
                client.delete("/sessions/bench-warm")
    finally:
        if proc is not None:
            proc.terminate()
            proc.wait(timeout=30)
    paired = np.array(wall["session"]) - np.array(wall["plain"])
    total = float(np.median(server["session"]))
    return {
        "requests_per_kind": len(wall["plain"]),
        "p50_ms_without_session": float(np.median(wall["plain"])),
        "p50_ms_with_session": float(np.median(wall["session"])),
        "p50_added_ms": float(np.median(wall["session"]) - np.median(wall["plain"])),
        "paired_added_ms_median": float(np.median(paired)),
        "server_track_ms_median": float(np.median(track_ms)),
        "server_track_ms_p95": float(np.percentile(track_ms, 95)),
        "server_total_ms_median": total,
        "track_share_of_total": float(np.median(track_ms)) / total if total > 0 else None,
    }


def main(args: argparse.Namespace) -> int:
    from app.api.session_sqlite import SqliteStore
    from app.api.session_store import MemoryStore
    from app.api.sessions import Sessions
    from app.bench.harness import bench_map
    from app.describe.extract import read_gray
    from app.localize import localize
    from app.localize.tracking.filter import TrackConfig, update
    from app.localize.tracking.motion import route_of
    from app.localize.tracking.state_bytes import encode_state
    from app.maps.store import open_map

    map_dir = bench_map(args.map)
    ref_map = open_map(map_dir)
    ids = np.asarray(ref_map.image_ids)
    picks = ids[np.linspace(0, ids.size - 1, min(args.frames, ids.size)).astype(int)]
    paths = [map_dir / "images" / ref_map.image(int(i)).name for i in picks]
    print(f"map {ref_map.name}: {ids.size} references; {len(paths)} frames x {args.rounds}")
    http = _http(map_dir, args.url, paths, args.rounds)
    print("over HTTP, each frame with and without a session:")
    print(json.dumps(http, indent=1))
    grays = [read_gray(p) for p in paths]
    config = TrackConfig()
    route = route_of(ref_map, config.motion)
    results = [localize(ref_map, g) for g in grays]
    ms: dict[str, list[float]] = {"filter": [], "memory": [], "sqlite": []}
    with tempfile.TemporaryDirectory(prefix="vpr-bench-sessions-") as tmp:
        stores = {
            "memory": Sessions(MemoryStore(300.0, 64), config),
            "sqlite": Sessions(SqliteStore(Path(tmp), 300.0, 64), config),
        }
        state = None
        for rnd in range(args.rounds):
            for result in results:
                t0 = time.perf_counter()
                state, _ = update(route, state, result.evidence, config)
                ms["filter"].append((time.perf_counter() - t0) * 1e3)
                for name, sessions in stores.items():
                    t0 = time.perf_counter()
                    sessions.track(f"bench-{rnd}", ref_map, result.evidence)
                    ms[name].append((time.perf_counter() - t0) * 1e3)
    assert state is not None
    print(f"{'in process, per frame':<28}{'median ms':>10}{'p95 ms':>10}")
    steps = {}
    for name, label in (
        ("filter", "filter step"),
        ("memory", "session, in memory"),
        ("sqlite", "session, SQLite (workers)"),
    ):
        v = np.asarray(ms[name])
        steps[name] = {"median_ms": float(np.median(v)), "p95_ms": float(np.percentile(v, 95))}
        print(f"{label:<28}{steps[name]['median_ms']:>10.3f}{steps[name]['p95_ms']:>10.3f}")
    row = len(encode_state(state))
    tracemalloc.start()
    held = Sessions(MemoryStore(300.0, args.sessions), config)
    before = tracemalloc.take_snapshot()
    for s in range(args.sessions):
        for result in results[:3]:
            held.track(f"s{s}", ref_map, result.evidence)
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    heap = sum(d.size_diff for d in after.compare_to(before, "filename"))
    print(
        f"memory per session: state arrays {state.nbytes} B "
        f"({state.belief.shape[0]} speeds x {state.n_refs} references + hubs, float32); "
        f"SQLite row {row} B; heap of {args.sessions} in-memory sessions {heap} B = "
        f"{heap // max(1, args.sessions)} B each"
    )
    memory = {
        "state_bytes": int(state.nbytes),
        "sqlite_row_bytes": row,
        "sessions": args.sessions,
        "heap_bytes": int(heap),
        "heap_bytes_per_session": int(heap // max(1, args.sessions)),
    }
    figures = {"references": int(ids.size), "frames": len(paths), "rounds": args.rounds}
    write_figures(args.json, {**figures, "http": http, "in_process": steps, "memory": memory})
    return 0
