"""``python -m app bench surf``: arguments, the printed table and the figures (not the
timings themselves)."""

from __future__ import annotations

import json

import cv2
import numpy as np

from app.bench.surf import DEFAULT_IMAGES, REFERENCE
from app.cli import main


def test_bench_runs_on_the_vendored_reference_by_default(tmp_path, surf_reference, capsys):
    """A fresh clone has no ../shared: the default reference is the copy in tests/data."""
    assert REFERENCE.resolve() == surf_reference.resolve()
    out = tmp_path / "surf.json"
    assert main(["bench", "surf", "--repeat", "10", "--warmup", "0", "--json", str(out)]) == 0
    figures = json.loads(out.read_text())
    assert set(figures) == {"threshold", "threads", "runs", "first_call_ms", "images"}
    assert [row["image"] for row in figures["images"]] == [f"{n}.png" for n in DEFAULT_IMAGES]
    opencv = json.loads((surf_reference / "opencv_figures.json").read_text())["timings"]
    for row in figures["images"]:
        assert (row["width"], row["height"]) == (640, 480) and row["keypoints"] > 0
        assert 0 < row["min_ms"] <= row["median_ms"] and row["cpu_ms"] > 0
        theirs = next(
            t for t in opencv if t["image"] == row["image"] and t["hessian_threshold"] == 400
        )
        assert row["opencv_ms"] == theirs["detect_and_compute_ms_1thread_median"]
        assert row["ratio"] > 0 and abs(row["ratio"] * row["opencv_ms"] - row["median_ms"]) < 1e-6
    printed = capsys.readouterr().out
    assert all(f"{n}.png" in printed for n in DEFAULT_IMAGES)


def test_bench_says_which_reference_to_pass(tmp_path, capsys):
    assert main(["bench", "surf", "--reference", str(tmp_path)]) == 2
    assert "--reference" in capsys.readouterr().err


def test_bench_prints_one_row_per_image(tmp_path, capsys):
    rng = np.random.default_rng(5)
    img = cv2.GaussianBlur(rng.integers(0, 256, (96, 128), dtype=np.uint8), (0, 0), 2.0)
    path = tmp_path / "noise.png"
    cv2.imwrite(str(path), img)
    assert main(["bench", "surf", "--image", str(path), "--repeat", "10", "--warmup", "1"]) == 0
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.startswith("noise.png"))
    fields = row.split()
    assert fields[1] == "128x96"
    assert int(fields[2]) > 0  # keypoints
    assert float(fields[4]) <= float(fields[3])  # min <= median
    assert fields[-2:] == ["-", "-"]  # no OpenCV figure for this image


def test_bench_refuses_too_few_runs_and_bad_threads(capsys):
    assert main(["bench", "surf", "--repeat", "3"]) == 2
    assert main(["bench", "surf", "--threads", "0"]) == 2
    assert "--threads" in capsys.readouterr().err
