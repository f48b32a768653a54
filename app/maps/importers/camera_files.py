"""Turn a folder of photos with one K/R/C camera file each into a csv map source.

Camera files (the layout of Strecha et al. 2008's ground truth, ``<photo name>.camera``):

    K      3 lines, 3x3 intrinsics in pixels of the photo
    dist   1 line, distortion (must be zero: the photos are undistorted)
    R      3 lines, rotation whose columns are the camera axes in world coordinates
    C      1 line, camera centre in world coordinates
    size   1 line, width height

so R is camera-to-world and C the centre, the project's conventions. ``convert`` writes
``OUT/images/`` (optionally every n-th photo, optionally downscaled as a robot camera would
deliver them, with K scaled alike) and ``OUT/poses.csv`` with full cameras
(name,label,x,y,z,qw,qx,qy,qz,fx,fy,cx,cy), which ``map build`` reads and triangulates, and
``evaluate pose --queries`` takes as ground truth.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from app.errors import InvalidSource
from app.maps.cameras import scale_intrinsics
from app.maps.importers.common import IMAGE_SUFFIXES, image_dir, number
from app.rotations import quaternion_from_matrix

CAMERA_DIRS = ("gt_dense_cameras", "cameras", ".")


@dataclass(frozen=True)
class CameraFile:
    """One photo's camera: K (3, 3), R (3, 3) camera-to-world, C (3,), size (width, height)."""

    K: np.ndarray
    R: np.ndarray
    C: np.ndarray
    size: tuple[int, int]


def read_camera_file(path: Path) -> CameraFile:
    """Parse a K/R/C camera file (module docstring); InvalidSource naming the bad line."""
    lines = [ln.split() for ln in Path(path).read_text().splitlines() if ln.strip()]
    if len(lines) < 9:
        raise InvalidSource(f"{path}: expected 9 lines (K, dist, R, C, size), got {len(lines)}")

    def row(i: int, n: int) -> list[float]:
        if len(lines[i]) < n:
            raise InvalidSource(f"{path} line {i + 1}: expected {n} numbers")
        return [number(v, f"{path} line {i + 1}") for v in lines[i][:n]]

    K = np.array([row(i, 3) for i in range(3)])
    dist = np.array(row(3, 3))
    R = np.array([row(i, 3) for i in range(4, 7)])
    C = np.array(row(7, 3))
    w, h = (int(v) for v in row(8, 2))
    if np.any(dist != 0):
        raise InvalidSource(f"{path}: non-zero distortion {dist.tolist()}; undistort the photos")
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0:
        raise InvalidSource(f"{path}: R is not a rotation matrix")
    return CameraFile(K, R, C, (w, h))


def camera_path(root: Path, photo: Path) -> Path | None:
    for d in CAMERA_DIRS:
        p = root / d / f"{photo.name}.camera"
        if p.is_file():
            return p
    return None


def convert(
    root: Path | str,
    out: Path | str,
    width: int | None = None,
    every: int = 1,
    offset: int = 0,
    quality: int = 95,
) -> list[str]:
    """Write the csv source of ``root`` into ``out``; returns the photo names written.

    width: downscale photos to this width (cv2.INTER_AREA, K scaled with the pixel-centre
    rule); every, offset: keep photos offset, offset + every, ... in name order (every 2,
    offset 0 the even ones); quality: of JPEG output (other photos are written as PNG).
    """
    root, out = Path(root), Path(out)
    if every < 1 or not 0 <= offset < every:
        raise ValueError(f"need every >= 1 and 0 <= offset < every, got {every}, {offset}")
    photos = sorted(p for p in image_dir(root).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    photos = [p for p in photos if camera_path(root, p) is not None]
    if not photos:
        raise InvalidSource(f"{root}: no photo with a <name>.camera file in {CAMERA_DIRS}")
    (out / "images").mkdir(parents=True, exist_ok=True)
    rows, names = [], []
    for photo in photos[offset::every]:
        cam = read_camera_file(camera_path(root, photo))  # type: ignore[arg-type]
        img = cv2.imread(str(photo), cv2.IMREAD_COLOR)
        if img is None:
            raise InvalidSource(f"{photo}: cannot be read as an image")
        h0, w0 = img.shape[:2]
        if (w0, h0) != cam.size:
            raise InvalidSource(f"{photo}: {w0}x{h0} but its camera file says {cam.size}")
        k = np.array([cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2]])
        if width is not None and width != w0:
            s = width / w0
            img = cv2.resize(img, (width, round(h0 * s)), interpolation=cv2.INTER_AREA)
            k = scale_intrinsics(k, s)
        jpeg = photo.suffix.lower() in (".jpg", ".jpeg")
        name = photo.stem + (".jpg" if jpeg else ".png")
        params = [cv2.IMWRITE_JPEG_QUALITY, quality] if jpeg else []
        if not cv2.imwrite(str(out / "images" / name), img, params):
            raise OSError(f"could not write {out / 'images' / name}")
        q = quaternion_from_matrix(cam.R)
        rows.append([name, photo.stem, *cam.C, *q, *k])
        names.append(name)
    with open(out / "poses.csv", "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["name", "label", "x", "y", "z", "qw", "qx", "qy", "qz", "fx", "fy", "cx", "cy"])
        w.writerows([[r[0], r[1], *(repr(float(v)) for v in r[2:])] for r in rows])
    return names
