"""`evaluate pose`: report.json keys and figures on the small scene, the command line."""

from __future__ import annotations

import csv
import json
import os
import sys
from pathlib import Path

import cv2
import pytest

from app.cli import main
from app.maps.importers import load_source

KEYS = {
    "n_queries",
    "pnp_failed",
    "position_error_median",
    "position_error_p90",
    "rotation_error_median_deg",
    "rotation_error_p90_deg",
    "within_0_25m_2deg",
    "within_0_5m_5deg",
    "query_ms_median",
    "coverage_95",
    "coverage_95_orientation",
}
ERROR_KEYS = KEYS - {
    "n_queries",
    "pnp_failed",
    "query_ms_median",
    "coverage_95",
    "coverage_95_orientation",
}


def _queries(scene: Path, out: Path, sequences: tuple[int, ...], full: bool = True) -> Path:
    (out / "images").mkdir(parents=True)
    header = ["name", "label", "x", "y", "z", "qw", "qx", "qy", "qz", "fx", "fy", "cx", "cy"]
    with open(out / "poses.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header if full else header[:5])
        for im in load_source(scene).images:
            if im.sequence in sequences:
                os.link(im.path, out / "images" / im.name)
                values = [*im.position, *im.orientation, *im.intrinsics]
                w.writerow([im.name, im.label, *values[: len(header) - 2 if full else 3]])
    return out


def test_evaluate_pose_writes_the_report(
    small_even_map_dir: Path, small_scene_dir: Path, tmp_path: Path
) -> None:
    queries = _queries(small_scene_dir, tmp_path / "q", (7, 15, 23, 31))
    out = tmp_path / "out"
    code = main(["evaluate", "pose", "--map", str(small_even_map_dir), "--queries", str(queries),
                 "--out", str(out), "--no-progress"])  # fmt: skip
    assert code == 0
    report = json.loads((out / "report.json").read_text())
    assert KEYS <= set(report) and ERROR_KEYS <= set(report["retrieval"])
    assert report["n_queries"] == 4 and report["pnp_failed"] == 0
    assert report["within_0_25m_2deg"] >= 0.75
    assert report["position_error_median"] < report["position_error_p90"] < 0.5
    assert (
        report["rotation_error_median_deg"] < 0.5 < report["retrieval"]["rotation_error_median_deg"]
    )
    assert report["query_ms_median"] > 0
    assert 0 <= report["recognition"]["top1_votes"] <= 1
    assert report["coverage_95"] in (0.0, 0.25, 0.5, 0.75, 1.0)
    assert report["coverage_95"] >= 0.75 and report["coverage_95_orientation"] >= 0.75
    rows = list(csv.DictReader((out / "queries.csv").read_text().splitlines()))
    assert [r["name"] for r in rows] == ["0007.png", "0015.png", "0023.png", "0031.png"]
    assert all(float(r["d2_position"]) >= 0 for r in rows)
    png = cv2.imread(str(out / "error_cdf.png"))
    assert png is not None and png.shape[1] > 500
    md = (out / "report.md").read_text()
    assert "pose (PnP)" in md and "0023.png" in md


def test_evaluate_pose_without_matplotlib_writes_all_but_the_figure(
    small_even_map_dir: Path,
    small_scene_dir: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # as in the container image
    queries = _queries(small_scene_dir, tmp_path / "q", (7, 15))
    out = tmp_path / "out"
    code = main(["evaluate", "pose", "--map", str(small_even_map_dir), "--queries", str(queries),
                 "--out", str(out), "--no-progress"])  # fmt: skip
    assert code == 0
    report = json.loads((out / "report.json").read_text())
    assert report["files"] == ["report.json", "queries.csv", "report.md"]
    assert sorted(p.name for p in out.iterdir()) == sorted(report["files"])
    assert report["n_queries"] == 2 and "vpr-localize[figures]" in report["figures_missing"]
    assert "PNG figures left out" in (out / "report.md").read_text()
    assert "note: PNG figures left out" in capsys.readouterr().err


def test_photos_of_other_places_give_the_chance_level(
    small_even_map_dir: Path, small_scene_dir: Path, surf_reference: Path, tmp_path: Path
) -> None:
    queries = _queries(small_scene_dir, tmp_path / "q", (11,))
    out = tmp_path / "out"
    code = main(["evaluate", "pose", "--map", str(small_even_map_dir), "--queries", str(queries),
                 "--out", str(out), "--outside", str(surf_reference / "images"),
                 "--no-progress"])  # fmt: skip
    assert code == 0
    report = json.loads((out / "report.json").read_text())
    chance = report["outside"]
    assert chance["n_photos"] == 8 and chance["posed"] == 0
    assert chance["floor"] == report["pose_config"]["min_inliers"]
    assert 0 <= chance["pnp_inliers_max"] < chance["floor"]
    rows = list(csv.DictReader((out / "outside.csv").read_text().splitlines()))
    assert len(rows) == 8 and {r["posed"] for r in rows} == {"False"}
    assert max(int(r["pnp_inliers"]) for r in rows) == chance["pnp_inliers_max"]
    assert (
        "outside.csv" in report["files"]
        and "Photos of other places" in (out / "report.md").read_text()
    )
    nowhere = str(tmp_path / "nowhere")
    code = main(["evaluate", "pose", "--map", str(small_even_map_dir), "--queries", str(queries),
                 "--out", str(out), "--outside", nowhere, "--no-progress"])  # fmt: skip
    assert code == 2


def test_queries_without_full_cameras_are_an_error(
    small_even_map_dir: Path, small_scene_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    queries = _queries(small_scene_dir, tmp_path / "q", (9,), full=False)
    code = main(["evaluate", "pose", "--map", str(small_even_map_dir), "--queries", str(queries),
                 "--out", str(tmp_path / "out"), "--no-progress"])  # fmt: skip
    assert code == 2
    assert "no full camera" in capsys.readouterr().err


def test_error_summary_hand_checked() -> None:
    import numpy as np

    from app.evaluation.pose import error_summary

    nan = float("nan")
    s = error_summary(np.array([0.1, 0.3, 0.2, nan]), np.array([1.0, 1.0, 3.0, nan]))
    assert s["position_error_median"] == 0.2 and s["rotation_error_median_deg"] == 1.0
    assert s["within_0_25m_2deg"] == 0.25  # 0.2 m is too far turned (3 deg), nan is a miss
    assert s["within_0_5m_5deg"] == 0.75
    # no rotations (references without orientation): positions still summarised
    s = error_summary(np.array([0.1, 0.3]), np.array([nan, nan]))
    assert s["position_error_median"] == 0.2 and s["rotation_error_median_deg"] is None
    assert s["within_0_5m_5deg"] == 0.0


def test_coverage_hand_checked() -> None:
    import numpy as np

    from app.evaluation.pose import coverage

    nan, inf = float("nan"), float("inf")
    # chi2(3) 95 %: 7.815; NaN = not posed (left out), inf = a singular covariance (outside)
    c = coverage(np.array([1.0, 7.8, 7.9, nan, inf]), np.array([0.1, 0.1, 0.1, nan, 0.1]))
    assert c == {"coverage_95": 0.5, "coverage_95_orientation": 1.0}
    assert coverage(np.array([nan]), np.array([nan])) == {
        "coverage_95": None,
        "coverage_95_orientation": None,
    }
