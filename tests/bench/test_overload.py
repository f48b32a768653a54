"""``python -m app bench overload``, tiny: two clients of small photos beside a 4 Hz robot."""

from __future__ import annotations

from pathlib import Path


def test_bench_overload_answers_only_200_or_503(bench, small_map_dir: Path):
    fig = bench(
        "overload", "--map", small_map_dir, "--clients", "2", "--megapixels", "0.5",
        "--duration", "3", "--baseline", "1.5", "--robot-hz", "4", "--rounds", "1",
        "--warmup", "1",
    )  # fmt: skip
    assert fig["clients"] == 2 and fig["backoff"] and fig["unexpected"] == []
    assert 0 < fig["photo_mib"][0] <= fig["photo_mib"][1]
    assert 0 < fig["max_sampled_rss_mb"] <= fig["peak_rss_mb"]
    for kind in ("robot_alone", "robot_loaded", "big_photos"):
        tally = fig[kind]
        assert set(tally["statuses"]) <= {"200", "503"}, kind
        assert sum(tally["statuses"].values()) == tally["answers"] > 0, kind
        assert tally["localized"] <= tally["statuses"].get("200", 0)
        if tally["statuses"].get("200", 0):
            assert _ordered(tally["ok_ms"]), kind
    assert fig["robot_p50_loaded_over_alone"] > 0


def _ordered(p: dict) -> bool:
    return bool(0 < p["p50"] <= p["p95"] <= p["p99"])
