"""`python -m app bench prior --photos DIR --queries DIR --out MAPDIR`: what ``near`` saves on
a big map, and that it never answers a reference outside its radius.

The big map replicates a route: the photos of ``--photos`` (a folder with ``poses.csv``)
``--copies`` times, copy c shifted by ``c * --shift`` map units in x, as if the same street
were found in many parts of a town (every copy is a perfect look-alike of the others: the
hardest case for a prior to be useful, and one where recognition without it cannot tell the
copies apart). Each reference is extracted and indexed as in any map (``map build``'s
defaults: the robust preset, an HNSW index past 2k descriptors, or ``--index``; storage only, no
calibration; each distinct photo is extracted once and its copies share its features).
Then every photo of ``--queries`` (the same route, another walk) is localized in process
(numpy's BLAS on one thread, as the server runs it) twice, alternating which goes first:
without a prior, and with ``near`` = its true position in one copy and ``radius``. Printed:
the medians of both and their ratio, the k-NN search's share, R@1 (within ``--tolerance`` of
the truth in that copy) of both, and how many answered references lay outside the radius
(must be 0).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--photos", type=Path, required=True, help="the route (a poses.csv folder)")
    p.add_argument("--queries", type=Path, required=True, help="queries on that route")
    p.add_argument("--out", type=Path, required=True, help="where the big map is built")
    p.add_argument("--copies", type=int, default=50, help="copies of the route (default 50)")
    p.add_argument("--shift", type=float, default=1000.0, help="x offset between copies")
    p.add_argument("--radius", type=float, default=10.0, help="the prior's radius (default 10)")
    p.add_argument("--copy", type=int, default=None, help="the copy queried (default: middle)")
    p.add_argument("--tolerance", type=float, default=2.0, help="R@1 tolerance (default 2)")
    p.add_argument("--limit", type=int, default=None, help="at most N queries")
    p.add_argument("--reuse", action="store_true", help="reuse a map already built at --out")
    p.add_argument("--workers", type=int, default=None, help="extraction processes")
    p.add_argument(
        "--index",
        default="auto",
        help="the big map's index kind: auto (HNSW; two-stage past 1M descriptors), ivf, flat",
    )


def big_source(photos: Path, copies: int, shift: float) -> Any:
    """The MapSource of ``copies`` copies of a route, copy c at +c * shift in x."""
    from dataclasses import replace

    from app.maps.importers import load_source
    from app.maps.model import MapSource

    src = load_source(photos)
    images = []
    for c in range(copies):
        for im in src.images:
            images.append(replace(
                im, name=f"copy{c:03d}/{im.name}", position=im.position + [c * shift, 0.0, 0.0],
                sequence=c * len(src.images) + im.sequence, label=f"copy{c:03d}",
            ))  # fmt: skip
    return MapSource(images=tuple(images), name=f"{src.name}-x{copies}")


def main(args: argparse.Namespace) -> int:
    from app.describe.extract import read_gray
    from app.localize import localize
    from app.localize.place.prior import Prior
    from app.maps.build import build_map
    from app.maps.importers import load_source
    from app.maps.store import open_map

    if args.copies < 1 or not args.radius > 0:
        raise SystemExit("--copies must be >= 1 and --radius > 0")
    t0 = time.perf_counter()
    if not (args.reuse and (args.out / "manifest.json").is_file()):
        from app.describe.config import DEFAULT_PRESET, preset_config, resolve_working_width
        from app.describe.pool import extract_all
        from app.maps.build import full_cameras, photo_widths

        route = load_source(args.photos)
        cfg = resolve_working_width(
            preset_config(DEFAULT_PRESET), photo_widths(route), full_cameras(route)
        )
        once = extract_all([im.path for im in route.images], cfg, args.workers, bar=True)
        build_map(big_source(args.photos, args.copies, args.shift), args.out, cfg,
                  bar=True, overwrite=True, features=once * args.copies,
                  index_kind=args.index)  # fmt: skip
        print(f"built {args.out} in {time.perf_counter() - t0:.0f} s")
    from app.api.threads import numpy_blas_single_thread

    numpy_blas_single_thread()  # answers timed with the server's BLAS (app/api/app.py)
    ref_map = open_map(args.out)
    info = ref_map.info()
    print(f"map: {info['images']} references, {info['descriptors']} descriptors, "
          f"index {info['index']['kind']}")  # fmt: skip
    copy = args.copies // 2 if args.copy is None else args.copy
    queries = sorted(load_source(args.queries).images, key=lambda im: im.sequence)
    queries = queries[: args.limit] if args.limit else queries
    times: dict[str, list[float]] = {"all": [], "near": []}
    knn: dict[str, list[float]] = {"all": [], "near": []}
    right = {"all": 0, "near": 0}
    outside = 0
    localize(ref_map, read_gray(queries[0].path))  # warm: kernels, caches
    for n, q in enumerate(queries):
        gray = read_gray(q.path)
        truth = q.position + [copy * args.shift, 0.0, 0.0]
        prior = Prior(truth, args.radius)
        order = ("all", "near") if n % 2 == 0 else ("near", "all")
        for kind in order:
            t = time.perf_counter()
            res = localize(ref_map, gray, k=10, prior=prior if kind == "near" else None)
            times[kind].append((time.perf_counter() - t) * 1e3)
            knn[kind].append(res.timings.knn_ms)
            if res.matches:
                top = res.matches[0].position
                # without a prior, any copy of the right place is the right place
                off = (top - truth)[0] % args.shift if kind == "all" else (top - truth)[0]
                off = min(abs(off), abs(args.shift - abs(off))) if kind == "all" else abs(off)
                right[kind] += bool(
                    np.hypot(off, np.linalg.norm((top - truth)[1:])) <= args.tolerance
                )
            if kind == "near":
                outside += sum(
                    float(np.linalg.norm(m.position - truth)) > args.radius for m in res.matches
                )
    med = {k: statistics.median(v) for k, v in times.items()}
    out = {
        "references": info["images"],
        "descriptors": info["descriptors"],
        "queries": len(queries),
        "radius": args.radius,
        "ms_median_without": round(med["all"], 1),
        "ms_median_near": round(med["near"], 1),
        "speedup": round(med["all"] / med["near"], 2),
        "knn_ms_median_without": round(statistics.median(knn["all"]), 1),
        "knn_ms_median_near": round(statistics.median(knn["near"]), 1),
        "recall_at_1_without": round(right["all"] / len(queries), 3),
        "recall_at_1_near": round(right["near"] / len(queries), 3),
        "matches_outside_radius": int(outside),
    }
    print(json.dumps(out, indent=1))
    return 0 if outside == 0 else 1
