"""``bench map --add-round N``: a second round added photo by photo, as ``POST
/admin/references`` adds it, and what it costs the writes and the searches.

On a copy of the benchmark map, N of the scene's photos are added one by one as round 1
(``MapWriter.add``); the figures: each add's time (median, p90, the slowest: a compaction
when one falls due), the compactions, and the k-NN search that place recognition runs (a
photo's 1000 strongest descriptors, k 16, efSearch 16) on the map before the adds, after them
and after opening the grown map from disk, as a ratio to the first in the same run.
"""

from __future__ import annotations

import shutil
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

from app.bench.harness import median_s

QUERY_DESCRIPTORS = 1000
KNN = 16
EF_SEARCH = 16


def _search_ms(snapshot: Any, queries: np.ndarray, repeat: int) -> float:
    return 1000 * median_s(lambda: snapshot.search(queries, KNN, EF_SEARCH), max(repeat, 5))


def added_round(out: Path, scene: Path, n: int, repeat: int, bar: bool = True) -> dict[str, Any]:
    """The figures of adding ``n`` photos of ``scene`` to a copy of the map at ``out``."""
    from app.maps.store import open_map
    from app.maps.writer import MapWriter
    from app.progress import Stage

    work = out.parent / f"{out.name}-roundbench"
    shutil.rmtree(work, ignore_errors=True)
    shutil.copytree(out, work)
    try:
        writer = MapWriter(work)
        first = writer.snapshot
        photo = int(first.image_ids[len(first.image_ids) // 2])
        q = np.ascontiguousarray(first.image_features(photo).descriptors[:QUERY_DESCRIPTORS])
        before = _search_ms(first, q, repeat)
        photos = sorted((scene / "images").iterdir())[:n]
        stage = Stage("add round", "photo", bar)
        adds, bases = [], {first.info()["base"]}
        for k, p in enumerate(photos):
            t0 = time.perf_counter()
            snap = writer.add(p, (1000.0 + k, 0.0, 0.0), name=f"round1-{k}.png", round=1)
            adds.append(1000 * (time.perf_counter() - t0))
            bases.add(snap.info()["base"])
            stage(k + 1, len(photos))
        grown = writer.snapshot
        after = _search_ms(grown, q, repeat)
        t0 = time.perf_counter()
        loaded = open_map(work)
        load_s = time.perf_counter() - t0
        reloaded = _search_ms(loaded, q, repeat)
        info = grown.info()
        return {
            "photos_added": len(photos),
            "add_ms_median": statistics.median(adds),
            "add_ms_p90": float(np.percentile(adds, 90)),
            "add_ms_max": max(adds),
            "compactions": len(bases) - 1,
            "pending_images": info["added_since_base"],
            "search_before_ms": before,
            "search_after_ms": after,
            "search_after_load_ms": reloaded,
            "search_ratio": after / before,
            "load_s": load_s,
        }
    finally:
        shutil.rmtree(work, ignore_errors=True)


def print_round(fig: dict[str, Any]) -> None:
    print(
        f"add round: {fig['photos_added']} photos, add median {fig['add_ms_median']:.0f} ms, "
        f"p90 {fig['add_ms_p90']:.0f} ms, slowest {fig['add_ms_max']:.0f} ms; "
        f"{fig['compactions']} compaction(s), {fig['pending_images']} photos still in the delta"
    )
    print(
        f"  k-NN of {QUERY_DESCRIPTORS} descriptors (k {KNN}, efSearch {EF_SEARCH}): before "
        f"{fig['search_before_ms']:.1f} ms, after {fig['search_after_ms']:.1f} ms "
        f"(x{fig['search_ratio']:.2f}), after loading the grown map "
        f"{fig['search_after_load_ms']:.1f} ms; load {fig['load_s']:.2f} s"
    )
