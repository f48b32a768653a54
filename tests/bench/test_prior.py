"""``bench prior`` on a tiny map of copies: it runs, times both ways and finds no answer
outside the radius; ``build_map`` with the photos' features given builds the same map."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from app.bench import prior as bench_prior


def test_bench_prior_on_copies_of_a_route(
    small_scene_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    lines = (small_scene_dir / "poses.csv").read_text().splitlines()
    route = tmp_path / "route"
    (route / "images").mkdir(parents=True)
    (route / "poses.csv").write_text("\n".join(lines[:9]) + "\n")  # 8 photos, no cameras kept
    for line in lines[1:9]:
        name = line.split(",")[0]
        (route / "images" / name).symlink_to(small_scene_dir / "images" / name)
    args = argparse.Namespace(
        photos=route, queries=route, out=tmp_path / "big", copies=3, shift=1000.0, radius=5.0,
        copy=None, tolerance=2.0, limit=4, reuse=False, workers=1, index="auto",
    )  # fmt: skip
    assert bench_prior.main(args) == 0
    out = capsys.readouterr().out
    report = json.loads(out[out.index("{") :])
    assert report["references"] == 24 and report["queries"] == 4
    assert report["matches_outside_radius"] == 0
    assert report["recall_at_1_near"] == 1.0  # the queries are the map's own photos
    assert report["ms_median_near"] > 0 and report["ms_median_without"] > 0
    from app.maps.store import open_map

    big = open_map(tmp_path / "big")
    first = [
        big.image(int(i)) for i in big.image_ids if big.image(int(i)).name.endswith("0001.png")
    ]
    assert sorted(float(r.position[0] - first[0].position[0]) for r in first) == [
        0.0,
        1000.0,
        2000.0,
    ]
    f0, f1 = big.features(int(first[0].id)), big.features(int(first[1].id))
    np.testing.assert_array_equal(f0.descriptors, f1.descriptors)  # copies share the features
