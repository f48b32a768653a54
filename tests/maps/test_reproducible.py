"""Builds are reproducible: the same photos and seed give the same files and the same answers,
whatever the number of extraction processes and FAISS threads."""

from __future__ import annotations

from pathlib import Path

import faiss
import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from app.describe.config import preset_config
from app.describe.extract import describe_file
from app.localize.place.recognize import recognize
from app.maps.build import build_map
from app.maps.importers import load_source
from app.maps.model import MapSource
from app.maps.store import open_map


def _build(source: MapSource, out: Path, workers: int, threads: int, kind: str) -> dict:
    before = faiss.omp_get_max_threads()
    faiss.omp_set_num_threads(threads)
    try:
        with threadpool_limits(threads):
            snap = build_map(source, out, preset_config("robust"), workers=workers, index_kind=kind)
    finally:
        faiss.omp_set_num_threads(before)
    return {rel: entry["crc32"] for rel, entry in snap.manifest["files"].items()}


@pytest.mark.parametrize("kind", ["hnsw", "two-stage"])
def test_same_photos_give_the_same_map_whatever_the_workers_and_threads(
    small_scene_dir: Path, tmp_path: Path, kind: str
) -> None:
    src = load_source(small_scene_dir)
    source = MapSource(images=src.images[:16], name="repro")
    one = _build(source, tmp_path / "one", workers=1, threads=1, kind=kind)
    two = _build(source, tmp_path / "two", workers=2, threads=2, kind=kind)
    assert one == two  # every file of the generation, byte for byte (CRC-32)
    map_one, map_two = open_map(tmp_path / "one"), open_map(tmp_path / "two")
    query = describe_file(src.images[20].path, map_one.extract_config)
    a, b = recognize(map_one, query), recognize(map_two, query)
    assert np.array_equal(a.order, b.order)
    assert np.array_equal(a.evidence.inliers, b.evidence.inliers)
