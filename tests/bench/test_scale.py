"""``python -m app bench scale``, tiny: a walk of six photos of the small scene, the walk
inside a map of 14 references (distractor views of one photo, then perturbed copies), both
served side by side over HTTP."""

from __future__ import annotations

import csv
import shutil
from pathlib import Path


def _walk(scene: Path, out: Path, rows: list[dict], x0: int) -> Path:
    """Photos of the scene as a walk folder: x = frame index, as GardensPoint's poses are."""
    out.mkdir()
    lines = ["name,label,x,y,z"]
    for n, r in enumerate(rows):
        shutil.copy(scene / "images" / r["name"], out / r["name"])
        lines.append(f"{r['name']},walk,{x0 + n},0,0")
    (out / "poses.csv").write_text("\n".join(lines) + "\n")
    return out


def test_bench_scale_figures(bench, small_scene_dir: Path, surf_reference: Path, tmp_path: Path):
    with open(small_scene_dir / "poses.csv") as f:
        rows = list(csv.DictReader(f))
    walk = _walk(small_scene_dir, tmp_path / "walk", rows[0:12:2], 0)
    queries = _walk(small_scene_dir, tmp_path / "queries", rows[1:7:2], 0)
    photos = tmp_path / "distractors"
    photos.mkdir()
    shutil.copy(sorted(surf_reference.rglob("*.png"))[0], photos / "other.png")
    fig = bench("scale", "--walk", walk, "--queries", queries, "--distractors", photos,
                "--sizes", "14", "--out", tmp_path / "work", "--max-real", "4",
                "--working-width", "320")  # fmt: skip
    walk_fig, big = fig["walk"], fig["14"]
    assert walk_fig["references"] == 6 and big["references"] == 14
    assert big["replicated"] == 14 - 6 - 4  # four views extracted, the rest copies of them
    assert big["descriptors"] > walk_fig["descriptors"] > 0
    assert big["disk_mb"] > walk_fig["disk_mb"] > 0
    assert big["build_s"] >= big["write_s"] > 0
    for served in (big["http"], big["walk_http"]):
        assert served["ready_s"] > 0 and served["http_p50_ms"] > 0
        assert served["rss_mb"] > 0 and served["peak_rss_mb"] >= served["rss_mb"]
        assert 0 <= served["recall_at_1"] <= 1 and 0 <= served["precision"] <= 1
    assert big["p50_ratio"] > 0
