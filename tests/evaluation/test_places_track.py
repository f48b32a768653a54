"""`evaluate places --session`: per-frame and tracked figures on the small scene."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from app.cli import main


@pytest.fixture(scope="module")
def outside(surf_reference: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Photos of places the small scene does not show (the SURF reference images)."""
    out = tmp_path_factory.mktemp("outside")
    for name in (
        "graf1_640x480.png",
        "aero1_640x480.png",
        "basketball1_640x480.png",
        "leuvenA_640x480.png",
        "box_in_scene.png",
    ):
        shutil.copy(surf_reference / "images" / name, out / name)
    return out


def test_evaluate_places_with_a_session(
    small_map_dir: Path, small_scene_dir: Path, outside: Path, tmp_path: Path
) -> None:
    code = main(
        [
            "evaluate",
            "places",
            "--map",
            str(small_map_dir),
            "--queries",
            str(small_scene_dir),
            "--tolerance",
            "3.0",
            "--out",
            str(tmp_path),
            "--session",
            "--outside",
            str(outside),
            "--no-progress",
        ]
    )
    assert code == 0
    r = json.loads((tmp_path / "report.json").read_text())
    for key in (
        "n_queries",
        "recall_at_1",
        "recall_at_5",
        "localized",
        "localized_correct",
        "precision",
        "recall_at_precision",
        "ece",
        "auc_pr",
        "query_ms_median",
        "track_localized_recall",
        "track_precision",
        "track_ece",
    ):
        assert key in r
    assert r["n_queries"] == 60
    # the map holds the photos themselves: frames are right, tracked or not
    assert r["recall_at_1"] >= 0.95 and r["track_recall_at_1"] >= 0.95
    assert r["track_precision"] >= 0.98 and r["track_localized"] >= 50
    assert r["kidnap_frames"] == "0-29, then 48-59"
    assert r["kidnap_frames_to_right"] is not None and r["kidnap_frames_to_right"] <= 5
    assert r["lost_outside_photos"] == 5
    assert r["lost_frames"] is not None and r["lost_frames"] <= 3
    assert r["outside_fresh_localized"] == 0
    assert r["track_localized_recall"] == r["track_localized_correct"] / r["n_queries"]
    assert (tmp_path / "reliability.png").read_bytes()[:4] == b"\x89PNG"
    assert 0 < r["track_state_bytes"] < 1_000_000 and r["track_ms_median"] > 0


def test_evaluate_places_refuses_a_missing_source(small_map_dir: Path, tmp_path: Path) -> None:
    code = main(
        [
            "evaluate",
            "places",
            "--map",
            str(small_map_dir),
            "--queries",
            str(tmp_path / "nope"),
            "--tolerance",
            "1",
            "--out",
            str(tmp_path),
        ]
    )
    assert code == 2
