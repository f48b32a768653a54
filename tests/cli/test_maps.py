"""``python -m app map ...``: build/info/add/remove/rebuild, and one-line errors (exit 2)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from app.maps.store import open_map

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture()
def tiny_source(small_scene: Path, tmp_path: Path) -> Path:
    """The first 4 photos of the small scene as a csv folder."""
    src = tmp_path / "src"
    (src / "images").mkdir(parents=True)
    lines = (small_scene / "poses.csv").read_text().splitlines()[:5]
    (src / "poses.csv").write_text("\n".join(lines) + "\n")
    for line in lines[1:]:
        name = line.split(",")[0]
        shutil.copy(small_scene / "images" / name, src / "images" / name)
    return src


def test_build_info_add_remove_rebuild(
    tiny_source: Path, tmp_path: Path, small_scene: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "map"
    assert (
        main(
            [
                "map",
                "build",
                str(tiny_source),
                "--out",
                str(out),
                "--workers",
                "1",
                "--quiet",
                "--max-keypoints",
                "300",
            ]
        )
        == 0
    )
    built = json.loads(capsys.readouterr().out)
    assert built["images"] == 4 and built["extract"]["max_keypoints"] == 300
    assert main(["map", "info", str(out), "--images"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert [im["name"] for im in info["image_list"]] == [
        "0001.png",
        "0002.png",
        "0003.png",
        "0004.png",
    ]
    assert all(im["n_keypoints"] <= 300 for im in info["image_list"])
    photo = small_scene / "images" / "0010.png"
    assert (
        main(
            [
                "map",
                "add",
                str(out),
                str(photo),
                "--x",
                "1",
                "--y",
                "2",
                "--z",
                "3",
                "--label",
                "new",
            ]
        )
        == 0
    )
    added = json.loads(capsys.readouterr().out)
    assert added["images"] == 5 and open_map(out).image(added["id"]).label == "new"
    assert main(["map", "remove", str(out), "1"]) == 0
    assert json.loads(capsys.readouterr().out)["images"] == 4
    assert (
        main(["map", "rebuild", str(out), "--quiet", "--workers", "1", "--max-keypoints", "100"])
        == 0
    )
    rebuilt = json.loads(capsys.readouterr().out)
    assert rebuilt["images"] == 4 and rebuilt["added_since_base"] == 0
    m = open_map(out)
    assert m.extract_config.max_keypoints == 100
    assert max(m.image(int(i)).n_keypoints for i in m.image_ids) <= 100
    assert 1 not in m.image_ids


def test_bad_source_is_one_line_exit_2(tiny_source: Path, tmp_path: Path) -> None:
    text = (tiny_source / "poses.csv").read_text().replace("0003.png", "missing.png")
    (tiny_source / "poses.csv").write_text(text)
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "app",
            "map",
            "build",
            str(tiny_source),
            "--out",
            str(tmp_path / "m"),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert lines == [
        f"error: poses.csv line 4: image 'missing.png' not found in {tiny_source / 'images'} "
        "(the photos sit beside poses.csv or in an images/ folder beside it)"
    ]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["map", "info", "{tmp}/none"], "not a map"),
        (["map", "remove", "{map}", "999"], "image 999 is not in map"),
        (["map", "build", "{tmp}", "--out", "{tmp}/x"], "cannot tell the format"),
    ],
)
def test_errors_exit_2(
    argv: list[str],
    message: str,
    small_map: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    m = tmp_path / "map"
    shutil.copytree(small_map, m)
    args = [a.format(tmp=tmp_path, map=m) for a in argv]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_default_map_is_built_once_even_when_raced(tmp_path: Path) -> None:
    recipe = json.loads((ROOT / "index" / "default.json").read_text())
    recipe["scene"] = {"preset": "small", "seed": 0}
    recipe["extract"]["max_keypoints"] = 200
    (tmp_path / "default.json").write_text(json.dumps(recipe))
    racer = subprocess.Popen(
        [sys.executable, "-m", "app", "map", "default", "--index-dir", str(tmp_path)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    from app.localize.prepare import ensure_default_map

    path = ensure_default_map(tmp_path)
    mine = (path / "manifest.json").stat().st_ino
    out, _ = racer.communicate(timeout=600)
    assert racer.returncode == 0 and json.loads(out)["images"] == 60
    assert (path / "manifest.json").stat().st_ino == mine  # nobody rebuilt it afterwards
    m = open_map(path)
    assert m.meta["recipe"]["scene"]["preset"] == "small" and m.extract_config.max_keypoints == 200
    assert not list(tmp_path.glob(".default-scene*"))  # the rendered scene was cleaned up
    assert ensure_default_map(tmp_path) == path
    assert (path / "manifest.json").stat().st_ino == mine


def test_the_default_map_logs_every_stage_with_counts_and_time_left(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    import logging

    from app.localize.prepare import ensure_default_map

    recipe = json.loads((ROOT / "index" / "default.json").read_text())
    recipe["scene"] = {"preset": "small", "seed": 0}
    recipe["extract"]["max_keypoints"] = 200
    (tmp_path / "default.json").write_text(json.dumps(recipe))
    watched: list[tuple[str, float | None, str]] = []  # what /ready shows while it builds
    with caplog.at_level(logging.INFO, logger="vpr-test"):
        ensure_default_map(
            tmp_path, log=logging.getLogger("vpr-test"), watch=lambda *a: watched.append(a)
        )
    lines = [r.getMessage() for r in caplog.records if r.name == "vpr-test"]
    stages = list(dict.fromkeys(s for s, _, _ in watched))
    assert stages == ["render", "extract", "index", "triangulate", "calibrate"]
    assert all(line.startswith("default map: ") for _, f, line in watched if f is not None)
    extract = [f for s, f, _ in watched if s == "extract"]
    assert extract == sorted(extract) and extract[-1] == 1.0
    assert lines[0].startswith("default map: building ")
    for stage, unit, total in (("render", "photo", 60), ("extract", "photo", 60)):
        mine = [line for line in lines if line.startswith(f"default map: {stage}: ")]
        assert len(mine) >= 3 and mine[-1].startswith(f"default map: {stage}: {total} {unit}s done")
        assert any(f"/{total} {unit}s (" in m for m in mine)  # counts
        took = mine[-1].rsplit(" done in ", 1)[1]
        if not (took.endswith(" s") and "min" not in took and int(took[:-2]) < 5):
            assert any(" left" in m for m in mine)  # a stage long enough to time says what is left
    index = [line for line in lines if line.startswith("default map: index: ")]
    assert index[-1].endswith("s") and " descriptors done in " in index[-1]
    assert any(line.startswith("default map: calibrate: done in ") for line in lines)
    assert lines[-1].startswith("default map: built in ")


def test_calibrate_measures_a_map_built_before_its_confidence_table(
    small_map_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A map whose calibration is of an earlier version (no confidence table) gets the
    current one from its own photos, without re-extracting them."""
    from app.maps.calibration_meta import MapCalibration
    from app.maps.writer import MapWriter

    m = tmp_path / "m"
    shutil.copytree(small_map_dir, m)
    writer = MapWriter(m)
    old = dict(writer.snapshot.meta["calibration"])
    old["version"] = 2
    old["places"] = {k: v for k, v in old["places"].items() if k != "confidence"}
    writer.set_meta("calibration", old)
    before = open_map(m)
    assert MapCalibration.of(before.meta).confidence_table is None
    capsys.readouterr()
    assert main(["map", "calibrate", str(m)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["current"] is True and out["confidence_table"] is True
    after = open_map(m)
    assert MapCalibration.of(after.meta).current
    # the same features: nothing was extracted again
    first = int(before.image_ids[0])
    np.testing.assert_array_equal(
        after.image_features(first).descriptors, before.image_features(first).descriptors
    )
