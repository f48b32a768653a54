"""`python -m app bench knn`: FAISS's exact k-NN of one photo's descriptors, pair by pair
(FAISS's default), as one matrix product (``app.maps.index.EXACT_BLAS_FROM``) and as the
service runs it (``app.maps.exact_knn``: products of fixed parts spread over the threads),
side by side.

The queries are 1,000 descriptors (a photo's, ``query_descriptors``), k = 16 (the k-NN's
neighbours), the bases the sizes of what a query searches exactly: a small map, a two-stage
map's or a prior's shortlist of 12 references, a prior of 21 and of 50 references (about
1,000 descriptors each). The descriptors are a map's own (``--map``; random unit vectors
without one: the cost does not depend on the values). Each size is timed with FAISS's default
threshold, with ours, and in parts, in turn, on 1 and 2 threads: the medians, and the
ratio of pair by pair to the parts.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

from app.bench.harness import add_json_argument, write_figures

FAISS_DEFAULT = 128_000  # FAISS 1.16's distance_compute_blas_threshold
SIZES = (2_000, 12_000, 21_000, 50_000)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--map", type=Path, default=None, help="a map whose descriptors to use")
    p.add_argument("--repeats", type=int, default=7, help="timed searches per case (default 7)")
    p.add_argument("-k", type=int, default=16, help="neighbours (default 16)")
    p.add_argument("--sizes", default=",".join(map(str, SIZES)),
                   help="reference descriptors searched (comma list)")  # fmt: skip
    add_json_argument(p)


def _descriptors(map_dir: Path | None, n: int, rng: np.random.Generator) -> np.ndarray:
    if map_dir is None:
        x = rng.standard_normal((n, 64)).astype(np.float32)
        return x / np.linalg.norm(x, axis=1, keepdims=True)
    from app.maps.store import open_map

    desc = np.asarray(open_map(map_dir).descriptors)
    rows = rng.choice(len(desc), n, replace=len(desc) < n)
    return np.ascontiguousarray(desc[np.sort(rows)], np.float32)


def main(args: argparse.Namespace) -> int:
    import faiss

    from app.maps.exact_knn import exact_knn
    from app.maps.index import EXACT_BLAS_FROM

    sizes = [int(v) for v in str(args.sizes).split(",") if v.strip()]
    if not sizes or min(sizes) < 1 or args.repeats < 1:
        raise SystemExit("--sizes must list positive counts and --repeats be >= 1")
    rng = np.random.default_rng(0)
    pool = _descriptors(args.map, 1_000 + max(sizes), rng)
    q, base = pool[:1_000], pool[1_000:]
    figures: dict[str, Any] = {"queries": len(q), "k": args.k}
    print(f"queries {len(q)}, k {args.k}; ms median of {args.repeats}")
    print("threads   base  pair-by-pair  product  parts  ratio")
    kinds = ("pair", "product", "parts")
    try:
        for threads in (1, 2):
            faiss.omp_set_num_threads(threads)
            for n in sizes:
                xb = base[:n]
                ms: dict[str, list[float]] = {kind: [] for kind in kinds}
                for r in range(args.repeats + 1):
                    for kind in kinds if r % 2 else kinds[::-1]:
                        faiss.cvar.distance_compute_blas_threshold = (
                            FAISS_DEFAULT if kind == "pair" else EXACT_BLAS_FROM
                        )
                        t0 = time.perf_counter()
                        if kind == "parts":
                            exact_knn(q, xb, args.k)
                        else:
                            faiss.knn(q, xb, args.k)
                        if r:  # the first round warms up
                            ms[kind].append((time.perf_counter() - t0) * 1e3)
                med = {kind: statistics.median(v) for kind, v in ms.items()}
                ratio = med["pair"] / med["parts"]
                figures[f"threads{threads}_base{n}"] = {
                    **{f"{kind}_ms": round(v, 2) for kind, v in med.items()},
                    "ratio": round(ratio, 2),
                }
                print(f"{threads:7d}  {n:5d}  {med['pair']:12.1f}  {med['product']:7.1f}  "
                      f"{med['parts']:5.1f}  {ratio:5.2f}")  # fmt: skip
    finally:
        faiss.cvar.distance_compute_blas_threshold = EXACT_BLAS_FROM
        faiss.omp_set_num_threads(os.cpu_count() or 1)
    write_figures(args.json, figures)
    return 0
