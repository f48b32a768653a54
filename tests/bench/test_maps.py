"""``python -m app bench map``, tiny: a few photos of the small scene, one run per figure."""

from __future__ import annotations

from pathlib import Path


def test_bench_map_times_build_add_load_and_ann(bench, small_scene_dir: Path, tmp_path: Path):
    out = tmp_path / "map"
    fig = bench(
        "map", "--scene", small_scene_dir, "--out", out, "--photos", "8", "--repeat", "1",
        "--workers", "1", "--add-round", "3",
    )  # fmt: skip
    assert fig["images"] == 8 and fig["descriptors"] > 0
    for key in ("build_s", "load_s", "search_ms", "extract_one_ms", "add_ms", "load_after_adds_s"):
        assert fig[key] > 0, key
    assert 0 < fig["photos_mb"] < fig["size_on_disk_mb"] and fig["peak_rss_mb"] > 0
    assert (out / "manifest.json").is_file()  # the copies it wrote on are gone
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map", "map.json"]
    added = fig["added_round"]
    assert added["photos_added"] == 3
    assert added["add_ms_median"] <= added["add_ms_p90"] <= added["add_ms_max"]
    assert added["pending_images"] + 0 <= 3 and added["compactions"] >= 0
    assert added["search_ratio"] > 0
    ann = fig["ann"]
    assert ann["k"] == 2 and len(ann["query_images"]) == 3 and ann["exact_ms_per_photo"] > 0
    for kind in ("hnsw", "ivf"):
        assert [row["param"] for row in ann[kind]] == (
            [8, 16, 32, 64] if kind == "hnsw" else [1, 4, 8, 16]
        )
        for row in ann[kind]:
            assert 0 <= row["recall_at_2"] <= 1 and row["speedup"] > 0
    vectors = [row["vectors"] for row in ann["hnsw_storage"]]
    assert vectors == ["float32", "float32", "fp16", "fp16", "8-bit", "8-bit"]
    mib = {row["vectors"]: row["index_mib"] for row in ann["hnsw_storage"]}
    assert mib["8-bit"] <= mib["fp16"] <= mib["float32"]
