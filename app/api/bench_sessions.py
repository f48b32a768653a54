"""`python -m app bench sessions [--map MAPDIR]`: what a robot session costs per frame.

Real evidence first: ``--frames`` photos of the map (evenly spread, in route order) are
localized as uploads. Then, interleaved frame by frame so that the shared machine's noise
falls on all alike, each frame's session step is timed: the filter alone, the step through
the in-memory store (one worker) and through the SQLite store (several workers), beside
the frame's own localize. Memory per session: the state's arrays, the stored (compressed)
row, and the Python heap that ``--sessions`` in-memory sessions hold (tracemalloc).
"""

from __future__ import annotations

import argparse
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--map", default=None, help="map directory (default: the default map)")
    parser.add_argument("--frames", type=int, default=30, help="frames localized (default 30)")
    parser.add_argument("--rounds", type=int, default=5, help="replays of them (default 5)")
    parser.add_argument("--sessions", type=int, default=64, help="sessions held (default 64)")


def main(args: argparse.Namespace) -> int:
    from app.api.session_store import MemoryStore, SqliteStore
    from app.api.sessions import Sessions
    from app.localize import localize
    from app.localize.route import route_of
    from app.localize.track import TrackConfig, encode_state, update
    from app.maps.extract import read_gray
    from app.maps.store import open_map

    if args.map is None:
        from app.localize.prepare import ensure_default_map

        map_dir = Path(ensure_default_map())
    else:
        map_dir = Path(args.map)
    ref_map = open_map(map_dir)
    ids = np.asarray(ref_map.image_ids)
    picks = ids[np.linspace(0, ids.size - 1, min(args.frames, ids.size)).astype(int)]
    grays = [read_gray(map_dir / "images" / ref_map.image(int(i)).name) for i in picks]
    config = TrackConfig()
    route = route_of(ref_map, config.motion)
    print(f"map {ref_map.name}: {ids.size} references, {len(grays)} frames x {args.rounds}")
    localize(ref_map, grays[0])  # warm: scorer, numba
    results = []
    ms: dict[str, list[float]] = {"localize": [], "filter": [], "memory": [], "sqlite": []}
    with tempfile.TemporaryDirectory(prefix="vpr-bench-sessions-") as tmp:
        stores = {
            "memory": Sessions(MemoryStore(300.0, 64), config),
            "sqlite": Sessions(SqliteStore(Path(tmp), 300.0, 64), config),
        }
        state = None
        for rnd in range(args.rounds):
            for gray in grays:
                t0 = time.perf_counter()
                result = localize(ref_map, gray)
                ms["localize"].append((time.perf_counter() - t0) * 1e3)
                if rnd == 0:
                    results.append(result)
                t0 = time.perf_counter()
                state, _ = update(route, state, result.evidence, config)
                ms["filter"].append((time.perf_counter() - t0) * 1e3)
                for name, sessions in stores.items():
                    t0 = time.perf_counter()
                    sessions.track(f"bench-{rnd}", ref_map, result.evidence)
                    ms[name].append((time.perf_counter() - t0) * 1e3)
        assert state is not None
        row = len(encode_state(state))
        base = float(np.median(ms["localize"]))
        print(f"{'per frame':<28}{'median ms':>10}{'p95 ms':>10}{'x localize':>12}")
        for name, label in (
            ("localize", "localize (the frame itself)"),
            ("filter", "filter step"),
            ("memory", "session, in memory"),
            ("sqlite", "session, SQLite (workers)"),
        ):
            v = np.asarray(ms[name])
            print(
                f"{label:<28}{np.median(v):>10.3f}{np.percentile(v, 95):>10.3f}"
                f"{np.median(v) / base:>12.4f}"
            )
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
        f"state arrays {state.nbytes / 1024:.1f} KiB per session "
        f"({state.belief.shape[0]} speeds x {state.n_refs} references, float32); "
        f"SQLite row {row / 1024:.1f} KiB; heap of {args.sessions} in-memory sessions "
        f"{heap / 1024:.0f} KiB = {heap / args.sessions / 1024:.1f} KiB each"
    )
    return 0
