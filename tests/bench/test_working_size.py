"""``python -m app bench working-size``, tiny: three queries, two working sizes."""

from __future__ import annotations

from pathlib import Path


def test_bench_working_size_rows(bench, small_map_dir: Path):
    fig = bench(
        "working-size", "--map", small_map_dir, "--sides", "160,320", "--megapixels", "0.3",
        "--queries", "3",
    )  # fmt: skip
    assert fig["queries"] == 3 and fig["references"] > 0
    rows = fig["rows"]
    assert [r["working"] for r in rows] == ["sent", 160, 320]
    assert rows[0]["size"] == "320x240"  # the map's photos as they are
    for row, side in zip(rows[1:], (160, 320), strict=True):
        w, h = (int(v) for v in row["size"].split("x"))
        assert max(w, h) == side
    for row in rows:
        assert min(row["decode_ms"], row["surf_ms"], row["search_ms"], row["peak_mib"]) > 0
        assert 0 <= row["neighbour"] <= 1 and row["median_m"] >= 0
    assert rows[0]["neighbour"] == 1.0  # the photos themselves find their neighbours
