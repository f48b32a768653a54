"""``python -m app bench maps-serve``, tiny: two maps of a few photos, one round."""

from __future__ import annotations

from pathlib import Path

import pytest


def test_bench_maps_serve_figures(bench, tiny_map_dir: Path, small_scene_dir: Path):
    fig = bench(
        "maps-serve", "--map", tiny_map_dir, "--frames", small_scene_dir / "images",
        "--n-frames", "2", "--requests", "3", "--rounds", "1", "--max-rebuilds", "2",
    )  # fmt: skip
    assert fig["errors"] == 0 and fig["answers_changed"] == 0
    assert fig["references_a"] == fig["references_b"] == 10
    assert fig["idle_ms"]["n"] == 3 and fig["during_rebuild_ms"]["n"] >= 1
    assert 1 <= fig["rebuilds"] <= 2 and all(s > 0 for s in fig["rebuild_s"])
    assert fig["generation_b"]["after"] > fig["generation_b"]["before"]
    assert fig["generation_a"]["after"] == fig["generation_a"]["before"]
    assert fig["load_1min"]["idle"] is not None and fig["during_external_rebuild_ms"] is None
    assert fig["ratio_p50"] == pytest.approx(
        fig["during_rebuild_ms"]["p50"] / fig["idle_ms"]["p50"]
    )
