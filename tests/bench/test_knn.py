"""``bench knn`` on a map's own descriptors: it times the three ways on both thread counts,
writes its figures, and leaves the service's exact-search threshold as it found it."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import faiss

from app.bench import knn as bench_knn
from app.maps.index import EXACT_BLAS_FROM


def test_bench_knn_times_pair_product_and_parts(small_map_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "knn.json"
    args = argparse.Namespace(map=small_map_dir, repeats=1, k=16, sizes="300,2000", json=out)
    assert bench_knn.main(args) == 0
    got = json.loads(out.read_text())
    assert got["queries"] == 1000 and got["k"] == 16
    for threads in (1, 2):
        for n in (300, 2000):
            row = got[f"threads{threads}_base{n}"]
            assert min(row["pair_ms"], row["product_ms"], row["parts_ms"]) > 0
            assert abs(row["ratio"] - row["pair_ms"] / row["parts_ms"]) < 0.02 * row["ratio"] + 0.01
    assert faiss.cvar.distance_compute_blas_threshold == EXACT_BLAS_FROM
