"""``python -m app bench http``, tiny: a real server of this checkout, four requests."""

from __future__ import annotations

from pathlib import Path


def test_bench_http_counts_add_up(bench, small_map_dir: Path, small_scene_dir: Path):
    fig = bench(
        "http", "--map", small_map_dir, "--frames", small_scene_dir / "images", "--n-frames",
        "2", "--requests", "4", "--rounds", "1", "--concurrency", "1",
    )  # fmt: skip
    assert fig["frames"] == 2 and fig["frame_size"] == "640x480"
    assert fig["requests"] == 4 and fig["errors"] == 0
    assert fig["wall_s"] > 0 and fig["throughput_per_s"] > 0
    assert _ordered(fig["latency_ms"])
    assert min(fig["in_process_ms"].values()) > 0
    assert fig["in_process_ms"]["knn"] <= fig["in_process_ms"]["search"]
    server = fig["server_ms"]
    assert set(server) == {"decode", "features", "search", "total"}
    assert server["features"] + server["search"] <= server["total"] < fig["latency_ms"]["p99"]
    assert fig["ratio_p50_to_surf"] > 0
    # the like-for-like ratio: the HTTP answer against the same localization in process
    local = fig["in_process_ms"]
    assert local["search"] < local["localize"] and fig["ratio_p50_to_localize"] > 0
    assert abs(fig["ratio_p50_to_localize"] * local["localize"] - fig["latency_ms"]["p50"]) < 1e-6
    assert (
        abs(fig["ratio_p50_to_surf"] * fig["in_process_ms"]["surf"] - fig["latency_ms"]["p50"])
        < 1e-6
    )


def _ordered(p: dict) -> bool:
    return bool(0 < p["p50"] <= p["p95"] <= p["p99"])
