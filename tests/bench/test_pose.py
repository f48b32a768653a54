"""``python -m app bench pose``, tiny: three photos with their cameras, one round."""

from __future__ import annotations

from pathlib import Path


def test_bench_pose_pairs_requests(bench, small_even_map_dir: Path, pose_queries: Path):
    fig = bench("pose", "--map", small_even_map_dir, "--queries", pose_queries, "--rounds", "1")
    assert fig["photos"] == 3 and fig["size"] == "320x240"
    assert fig["requests_per_kind"] == 3 and 0 < fig["poses"] <= 3
    assert fig["p50_ms_without_pose"] > 0 and fig["p50_ms_with_pose"] > 0
    added = fig["p50_ms_with_pose"] - fig["p50_ms_without_pose"]
    assert abs(fig["p50_added_ms"] - added) < 1e-6
    medians = fig["server_ms_medians"]
    assert set(medians) == {"off", "on"} and medians["off"]["pose"] == 0.0
    assert medians["on"]["pose"] > 0 and medians["on"]["features"] > 0
    cpu = fig["server_cpu_ms_per_request"]
    assert cpu["on"] >= 0 and cpu["off"] >= 0
    assert abs(fig["server_cpu_added_ms"] - (cpu["on"] - cpu["off"])) < 0.2
