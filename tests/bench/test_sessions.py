"""``python -m app bench sessions``, tiny: three frames, one round, two sessions held."""

from __future__ import annotations

from pathlib import Path


def test_bench_sessions_costs(bench, small_map_dir: Path):
    fig = bench(
        "sessions", "--map", small_map_dir, "--frames", "3", "--rounds", "1", "--sessions", "2"
    )
    assert fig["references"] > 0 and fig["frames"] == 3 and fig["rounds"] == 1
    http = fig["http"]
    assert http["requests_per_kind"] == 3
    assert http["p50_ms_without_session"] > 0 and http["p50_ms_with_session"] > 0
    assert 0 < http["server_track_ms_median"] <= http["server_track_ms_p95"]
    assert http["server_track_ms_median"] < http["server_total_ms_median"]
    assert 0 < http["track_share_of_total"] < 1
    for step in ("filter", "memory", "sqlite"):
        assert 0 < fig["in_process"][step]["median_ms"] <= fig["in_process"][step]["p95_ms"]
    memory = fig["memory"]
    # the belief: float32 per (speed, reference) and a few more rows, so > 4 B per reference
    assert memory["state_bytes"] > 4 * fig["references"]
    assert 0 < memory["sqlite_row_bytes"] and memory["sessions"] == 2
    assert memory["heap_bytes_per_session"] == memory["heap_bytes"] // 2 > 0
