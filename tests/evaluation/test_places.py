"""`evaluate places`: every report file, and figures that follow from the per-query rows."""

from __future__ import annotations

import csv
import json
import shutil
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.evaluation.calibration import expected_calibration_error
from app.evaluation.places import REPORT_KEYS, average_precision, evaluate_places
from app.maps.importers import load_source
from app.maps.store import open_map


@pytest.fixture(scope="module")
def queries_dir(small_scene_dir: Path, surf_reference: Path, tmp_path_factory: Any) -> Path:
    """Eight odd photos of the small scene (their true positions) and two of other places.

    Tolerance 3 m: the map's even photos are 2.4 m apart on the inner round, 2.9 m on the
    outer one, so the nearest reference of an odd photo lies within 3 m of it."""
    out = tmp_path_factory.mktemp("place-queries")
    with open(small_scene_dir / "poses.csv") as f:
        rows = [r for r in csv.DictReader(f) if int(r["name"][:4]) % 2 == 1][::3][:8]
    for r in rows:
        shutil.copy(small_scene_dir / "images" / r["name"], out / r["name"])
    lines = ["name,label,x,y,z"] + [f"{r['name']},q,{r['x']},{r['y']},{r['z']}" for r in rows]
    for n, name in enumerate(("graf1_640x480.png", "box.png")):  # nowhere near the scene
        shutil.copy(surf_reference / "images" / name, out / f"zz{n}.png")
        lines.append(f"zz{n}.png,outside,1000,1000,0")
    (out / "poses.csv").write_text("\n".join(lines) + "\n")
    return out


def test_evaluate_places_writes_its_report(
    small_even_map_dir: Path, queries_dir: Path, tmp_path: Path
) -> None:
    ref_map = open_map(small_even_map_dir)
    seen: list[int] = []
    report = evaluate_places(
        ref_map,
        load_source(queries_dir, "csv"),
        3.0,
        tmp_path,
        progress=lambda d, t: seen.append(d),
    )
    assert seen == list(range(1, 11))
    on_disk = json.loads((tmp_path / "report.json").read_text())
    assert tuple(on_disk)[: len(REPORT_KEYS)] == REPORT_KEYS and on_disk == report
    with open(tmp_path / "queries.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["name"] for r in rows] == sorted(r["name"] for r in rows)  # name order
    recognised = [r["recognised"] == "True" for r in rows]
    localized = [r["localized"] == "True" for r in rows]
    assert report["n_queries"] == 10
    assert report["recall_at_1"] == pytest.approx(np.mean(recognised))
    assert report["localized"] == sum(localized)
    assert report["localized_correct"] == sum(
        a and b for a, b in zip(localized, recognised, strict=True)
    )
    assert report["precision"] == report["localized_correct"] / report["localized"]
    assert report["recall_at_precision"] == report["localized_correct"] / report["n_queries"]
    conf = np.array([float(r["confidence"]) for r in rows])
    assert report["ece"] == pytest.approx(expected_calibration_error(conf, np.array(recognised)))
    assert 0.0 <= report["ece"] <= 1.0
    # the scene's photos are found, the two of other places are not claimed
    assert all(recognised[:8]) and not any(localized[8:])
    assert report["precision"] == 1.0 and report["localized"] >= 6
    assert all(float(r["query_ms"]) >= float(r["features_ms"]) for r in rows)
    assert all(0 < float(r["knn_ms"]) <= float(r["search_ms"]) for r in rows)
    assert 0 < report["knn_ms_median"] <= report["search_ms_median"]
    assert (tmp_path / "precision_recall.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "reliability.png").read_bytes()[:4] == b"\x89PNG"
    assert "| recall@1 |" in (tmp_path / "report.md").read_text()
    assert (report["features"], report["preset"]) == ("surf", ref_map.extract_config.preset)


def test_evaluate_places_refuses_bad_arguments(small_even_map_dir: Path, tmp_path: Path) -> None:
    from app.maps.model import MapSource

    ref_map = open_map(small_even_map_dir)
    with pytest.raises(ValueError, match="tolerance"):
        evaluate_places(ref_map, MapSource(images=()), 0.0, tmp_path)
    with pytest.raises(ValueError, match="no photos"):
        evaluate_places(ref_map, MapSource(images=()), 2.0, tmp_path)


def test_average_precision_hand_checked() -> None:
    # ranked by confidence: hit, miss, hit, miss -> (1/1 + 2/3) / 4 queries
    conf = np.array([0.9, 0.1, 0.8, 0.5])
    hit = np.array([True, False, False, True])
    assert average_precision(conf, hit) == pytest.approx((1.0 + 2.0 / 3.0) / 4.0)
    assert average_precision(np.zeros(3), np.zeros(3, bool)) == 0.0


def test_evaluate_places_without_matplotlib_writes_all_but_the_figure(
    small_even_map_dir: Path, queries_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # as in the container image
    report = evaluate_places(open_map(small_even_map_dir), load_source(queries_dir, "csv"), 3.0,
                             tmp_path)  # fmt: skip
    assert "vpr-localize[figures]" in report["figures_missing"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["queries.csv", "report.json", "report.md"]
    assert json.loads((tmp_path / "report.json").read_text()) == report
    assert report["figures_missing"] in (tmp_path / "report.md").read_text()
