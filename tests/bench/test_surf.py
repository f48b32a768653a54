"""``python -m app bench surf``: arguments and the printed table (not the timings)."""

from __future__ import annotations

import cv2
import numpy as np

from app.cli import main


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
