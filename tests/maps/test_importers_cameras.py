"""Full cameras in sources: poses.csv intrinsics, and photos with K/R/C camera files."""

from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from app.errors import InvalidSource
from app.maps.importers import load_source
from app.maps.importers.camera_files import convert, read_camera_file
from app.rotations import matrix_from_quaternion

HEADER = ["name", "label", "x", "y", "z", "qw", "qx", "qy", "qz", "fx", "fy", "cx", "cy"]


def _folder(tmp_path: Path, rows: list[list[str]], header: list[str] = HEADER) -> Path:
    (tmp_path / "images").mkdir()
    for r in rows:
        cv2.imwrite(str(tmp_path / "images" / r[0]), np.full((20, 30, 3), 128, np.uint8))
    with open(tmp_path / "poses.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)
    return tmp_path


def test_csv_rows_give_intrinsics(tmp_path: Path) -> None:
    src = load_source(
        _folder(
            tmp_path,
            [
                ["a.png", "", "0", "0", "0", "1", "0", "0", "0", "500", "510", "14.5", "9.5"],
                ["b.png", "", "1", "0", "0", "1", "0", "0", "0", "", "", "", ""],
            ],
        )
    )
    np.testing.assert_array_equal(src.images[0].intrinsics, [500, 510, 14.5, 9.5])
    assert src.images[1].intrinsics is None  # no cameras.json: unknown


@pytest.mark.parametrize(
    "cells, message",
    [
        (["500", "500", "", "9.5"], "need all of fx,fy,cx,cy"),
        (["0", "500", "14.5", "9.5"], "must be > 0"),
        (["500", "abc", "14.5", "9.5"], "column fy"),
        (["500", "inf", "14.5", "9.5"], "not a finite number"),
    ],
)
def test_bad_intrinsics_name_the_cell(tmp_path: Path, cells: list[str], message: str) -> None:
    folder = _folder(tmp_path, [["a.png", "", "0", "0", "0", "1", "0", "0", "0", *cells]])
    with pytest.raises(InvalidSource, match=message):
        load_source(folder)


def _camera_file(path: Path, K: np.ndarray, R: np.ndarray, C: np.ndarray, size: tuple) -> None:
    lines = [" ".join(map(repr, r)) for r in K.tolist()] + ["0 0 0"]
    lines += [" ".join(map(repr, r)) for r in R.tolist()] + [" ".join(map(repr, C.tolist()))]
    path.write_text("\n".join([*lines, f"{size[0]} {size[1]}"]) + "\n")


def test_camera_files_become_a_csv_source_with_full_cameras(tmp_path: Path) -> None:
    src = tmp_path / "scene"
    (src / "images").mkdir(parents=True)
    (src / "gt_dense_cameras").mkdir()
    K = np.array([[400.0, 0, 99.5], [0, 402.0, 63.5], [0, 0, 1]])
    rots = Rotation.from_euler("xyz", [[80, 5, 10], [85, -5, 20], [90, 0, 30], [95, 2, 40]],
                               degrees=True).as_matrix()  # fmt: skip
    for i, R in enumerate(rots):
        name = f"{i:04d}.jpg"
        cv2.imwrite(str(src / "images" / name), np.full((128, 200, 3), 60 + 30 * i, np.uint8))
        _camera_file(src / "gt_dense_cameras" / f"{name}.camera", K, R, np.array([i, 2.0, 1]),
                     (200, 128))  # fmt: skip
    cam = read_camera_file(src / "gt_dense_cameras" / "0002.jpg.camera")
    np.testing.assert_allclose(cam.R, rots[2])
    np.testing.assert_allclose(cam.K, K)
    names = convert(src, tmp_path / "odd", width=100, every=2, offset=1)
    assert names == ["0001.jpg", "0003.jpg"]
    out = load_source(tmp_path / "odd")
    assert cv2.imread(str(out.images[0].path)).shape == (64, 100, 3)
    # K halved with the pixel-centre rule: x' = (x + 0.5) / 2 - 0.5
    np.testing.assert_allclose(out.images[0].intrinsics, [200, 201, 49.5, 31.5])
    np.testing.assert_allclose(matrix_from_quaternion(out.images[1].orientation), rots[3],
                               atol=1e-9)  # fmt: skip
    np.testing.assert_allclose(out.images[1].position, [3, 2, 1])
    assert out.images[1].label == "0003"


def test_a_bad_camera_file_is_named(tmp_path: Path) -> None:
    (tmp_path / "images").mkdir()
    cv2.imwrite(str(tmp_path / "images" / "a.png"), np.zeros((10, 10, 3), np.uint8))
    bad = np.eye(3) * 2  # not a rotation
    _camera_file(tmp_path / "a.png.camera", np.eye(3), bad, np.zeros(3), (10, 10))
    with pytest.raises(InvalidSource, match="a.png.camera: R is not a rotation"):
        convert(tmp_path, tmp_path / "out")
    with pytest.raises(InvalidSource, match="no photo with a <name>.camera"):
        convert(tmp_path / "images", tmp_path / "out2")
