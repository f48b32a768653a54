"""Importers round-trip data written in their formats; bad sources are reported by name."""

from __future__ import annotations

import csv
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import scipy.io
from scipy.spatial.transform import Rotation

from app.errors import InvalidSource
from app.maps.importers import detect_format, load_source

W, H = 96, 72


def _photos(folder: Path, n: int, seed: int = 0) -> list[str]:
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    names = []
    for i in range(n):
        img = np.full((H, W, 3), 90, np.uint8)
        for _ in range(12):
            x, y = rng.integers(0, W), rng.integers(0, H)
            cv2.circle(
                img,
                (int(x), int(y)),
                int(rng.integers(3, 10)),
                rng.integers(0, 255, 3).tolist(),
                -1,
            )
        names.append(f"{i + 1:04d}.png")
        cv2.imwrite(str(folder / names[-1]), img)
    return names


def _poses(n: int, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(positions (n, 3), camera-to-world rotations (n, 3, 3))."""
    rng = np.random.default_rng(seed)
    R = Rotation.random(n, random_state=seed).as_matrix()
    return rng.uniform(-10, 10, (n, 3)), R


def _quat_close(q: np.ndarray, R: np.ndarray) -> None:
    w, x, y, z = q
    np.testing.assert_allclose(Rotation.from_quat([x, y, z, w]).as_matrix(), R, atol=1e-9)


def _write_csv(root: Path, names: list[str], pos: np.ndarray, R: np.ndarray | None) -> None:
    with open(root / "poses.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["name", "label", "x", "y", "z", "qw", "qx", "qy", "qz"])
        for i, name in enumerate(names):
            q = Rotation.from_matrix(R[i]).as_quat() if R is not None else None
            quat = [q[3], q[0], q[1], q[2]] if q is not None else ["", "", "", ""]
            w.writerow([name, f"L{i}", *(repr(float(v)) for v in pos[i]), *quat])


def test_csv_folder_round_trip(tmp_path: Path) -> None:
    names = _photos(tmp_path / "images", 4)
    pos, R = _poses(4)
    _write_csv(tmp_path, names, pos, R)
    assert detect_format(tmp_path) == "csv"
    src = load_source(tmp_path)
    assert [im.name for im in src.images] == names
    for i, im in enumerate(src.images):
        np.testing.assert_array_equal(im.position, pos[i])
        _quat_close(im.orientation, R[i])
        assert im.label == f"L{i}" and im.sequence == i + 1


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda root: (root / "poses.csv").unlink(), r"poses\.csv: poses file not found"),
        (
            lambda root: (root / "images" / "0002.png").unlink(),
            r"line 3: image '0002\.png' not found in .* \(the photos sit beside poses\.csv "
            r"or in an images/ folder beside it\)",
        ),
        (
            lambda root: _replace(root / "poses.csv", "L1,", "L1,abc"),
            r"line 3, column x: '.*' is not a number",
        ),
        (
            lambda root: _replace(root / "poses.csv", "name,", "nom,"),
            r"missing column\(s\) name; .* first line names the columns: "
            r"name,label,x,y,z\[,qw,qx,qy,qz\]\[,fx,fy,cx,cy\]",
        ),
    ],
)
def test_csv_bad_sources_are_named(tmp_path: Path, edit, message: str) -> None:
    names = _photos(tmp_path / "images", 3)
    _write_csv(tmp_path, names, *_poses(3))
    edit(tmp_path)
    with pytest.raises(InvalidSource, match=message):
        load_source(tmp_path, "csv")


@pytest.mark.parametrize("columns", [5, 4, 9])
def test_csv_without_header_names_the_header_it_needs(tmp_path: Path, columns: int) -> None:
    """A poses.csv of rows alone (the GardensPoint recipe's ImageNNN.jpg,day_left,NNN,0,0) is
    refused, not read by position: the message gives the header line and where photos go."""
    names = _photos(tmp_path, 2)
    rows = {
        5: [f"{n},day_left,{i},0,0" for i, n in enumerate(names)],
        4: [f"{n},{i},0,0" for i, n in enumerate(names)],
        9: [f"{n},day_left,{i},0,0,1,0,0,0" for i, n in enumerate(names)],
    }[columns]
    (tmp_path / "poses.csv").write_text("\n".join(rows) + "\n")
    with pytest.raises(InvalidSource) as err:
        load_source(tmp_path)
    text = str(err.value)
    assert "no header line" in text and repr(rows[0]) in text
    assert "name,label,x,y,z[,qw,qx,qy,qz][,fx,fy,cx,cy]" in text
    assert "photos sit beside poses.csv" in text
    # the header line added, the same rows load
    (tmp_path / "poses.csv").write_text(
        {5: "name,label,x,y,z", 4: "name,x,y,z", 9: "name,label,x,y,z,qw,qx,qy,qz"}[columns]
        + "\n"
        + "\n".join(rows)
        + "\n"
    )
    src = load_source(tmp_path)
    assert [im.name for im in src.images] == names
    assert [float(im.position[0]) for im in src.images] == [0.0, 1.0]


def _replace(path: Path, old: str, new: str) -> None:
    path.write_text(path.read_text().replace(old, new, 1))


def test_unreadable_image_is_named_at_build(tmp_path: Path) -> None:
    from app.maps.build import build_map

    names = _photos(tmp_path / "images", 2)
    _write_csv(tmp_path, names, *_poses(2))
    (tmp_path / "images" / names[1]).write_bytes(b"not a png")
    with pytest.raises(InvalidSource, match=r"image '0002\.png' .* cannot be read as an image"):
        build_map(load_source(tmp_path), tmp_path / "map", workers=1)
    assert not (tmp_path / "map").exists()


def test_paper_mat_round_trip(tmp_path: Path) -> None:
    names = _photos(tmp_path / "images", 5)
    pos, _ = _poses(5)
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(3, 7))
    obs = np.zeros((102, 3, 7))
    truth = []
    for p in range(7):
        for r, pic in enumerate(rng.choice(5, 3, replace=False)):
            x, y = rng.uniform(1, W), rng.uniform(1, H)
            obs[r, :, p] = (pic + 1, x, y)
            truth.append((p, pic, x - 1, y - 1))
    scipy.io.savemat(tmp_path / "points3D.mat", {"points3D": pts})
    scipy.io.savemat(tmp_path / "observations.mat", {"observations": obs})
    scipy.io.savemat(tmp_path / "cameras.mat", {"cameras": pos})
    assert detect_format(tmp_path) == "paper-mat"
    src = load_source(tmp_path)
    assert [im.name for im in src.images] == names
    np.testing.assert_allclose([im.position for im in src.images], pos)
    np.testing.assert_allclose(src.points3d, pts.T)
    got = sorted(zip(src.obs_point, src.obs_image, *src.obs_xy.T.astype(np.float64), strict=True))
    np.testing.assert_allclose(np.array(got), np.array(sorted(truth)), atol=1e-4)
    # a picture number outside 1..M is named
    obs[0, 0, 2] = 9
    scipy.io.savemat(tmp_path / "observations.mat", {"observations": obs})
    with pytest.raises(InvalidSource, match=r"point 3 row 1 names picture 9, outside 1\.\.5"):
        load_source(tmp_path)


def test_paper_mat_reads_the_small_scene(small_scene: Path) -> None:
    src = load_source(small_scene, "paper-mat")
    assert len(src.images) == 60 and src.images[0].intrinsics is not None
    assert src.points3d.shape[1] == 3 and len(src.obs_point) > 1000
    assert src.obs_image.max() < 60 and (src.obs_xy >= -0.5).all()
    # orientation and labels come from poses.csv beside the .mat files
    csv_src = load_source(small_scene, "csv")
    for a, b in zip(src.images, csv_src.images, strict=True):
        np.testing.assert_allclose(a.position, b.position)
        np.testing.assert_allclose(a.orientation, b.orientation)


def test_missing_mat_file_is_named(tmp_path: Path) -> None:
    _photos(tmp_path / "images", 2)
    scipy.io.savemat(tmp_path / "cameras.mat", {"cameras": np.zeros((2, 3))})
    scipy.io.savemat(tmp_path / "observations.mat", {"observations": np.zeros((102, 3, 1))})
    with pytest.raises(InvalidSource, match=r"points3D\.mat: file not found"):
        load_source(tmp_path)


def test_unknown_format_is_reported(tmp_path: Path) -> None:
    with pytest.raises(InvalidSource, match="cannot tell the format"):
        load_source(tmp_path)
    with pytest.raises(ValueError, match="valid formats: csv, paper-mat, colmap, bundler"):
        load_source(tmp_path, "ply")


def test_copy_of_scene_images_only(tmp_path: Path, small_scene: Path) -> None:
    shutil.copytree(small_scene / "images", tmp_path / "images")
    with pytest.raises(InvalidSource, match="cannot tell the format"):
        load_source(tmp_path)
