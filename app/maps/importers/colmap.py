"""Importer: a COLMAP text model (``cameras.txt``, ``images.txt``, ``points3D.txt``).

COLMAP stores world-to-camera poses (qw, qx, qy, qz, t: X_cam = R X_world + t), so the camera
centre is -R^T t and our camera-to-world orientation is R^T. COLMAP pixel coordinates put the
centre of the top-left pixel at (0.5, 0.5); OpenCV's (ours) at (0, 0), so 0.5 is subtracted
from principal points and observations. The model may sit in ``DIR``, ``DIR/sparse`` or
``DIR/sparse/0``; photos are looked up by name in ``DIR/images`` (or ``DIR``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from app.errors import InvalidSource
from app.maps.importers.common import number, sfm_source
from app.maps.model import MapSource, SourceImage
from app.rotations import matrix_from_quaternion, quaternion_from_matrix

FILES = ("cameras.txt", "images.txt", "points3D.txt")
SINGLE_FOCAL = (
    "SIMPLE_PINHOLE",
    "SIMPLE_RADIAL",
    "RADIAL",
    "SIMPLE_RADIAL_FISHEYE",
    "RADIAL_FISHEYE",
)


def model_dir(root: Path) -> Path | None:
    """The folder holding the three text files, or None."""
    for d in (root, root / "sparse", root / "sparse" / "0"):
        if all((d / f).is_file() for f in FILES):
            return d
    return None


def _lines(path: Path) -> list[tuple[int, str]]:
    """(line number, text) of non-comment lines, blank lines kept (images.txt needs them)."""
    text = path.read_text().splitlines()
    return [(n, t.strip()) for n, t in enumerate(text, 1) if not t.lstrip().startswith("#")]


def read_cameras(path: Path) -> dict[int, np.ndarray]:
    """camera id -> (fx, fy, cx, cy) in OpenCV pixel coordinates."""
    out = {}
    for n, line in _lines(path):
        if not line:
            continue
        parts = line.split()
        where = f"{path.name} line {n}"
        if len(parts) < 7:
            raise InvalidSource(f"{where}: expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS...")
        p = [number(v, where) for v in parts[4:]]
        if parts[1] in SINGLE_FOCAL:
            fx = fy = p[0]
            cx, cy = p[1], p[2]
        else:
            fx, fy, cx, cy = p[:4]
        out[int(number(parts[0], where))] = np.array([fx, fy, cx - 0.5, cy - 0.5])
    return out


def load(root: Path | str) -> MapSource:
    """Read a COLMAP text model (see module docstring)."""
    root = Path(root)
    d = model_dir(root)
    if d is None:
        raise InvalidSource(f"{root}: no COLMAP text model ({', '.join(FILES)}) found")
    cams = read_cameras(d / "cameras.txt")
    photos = root / "images" if (root / "images").is_dir() else root
    lines = [x for x in _lines(d / "images.txt")]
    while lines and not lines[-1][1]:
        lines.pop()
    images: list[SourceImage] = []
    points2d: dict[int, np.ndarray] = {}
    index_of: dict[int, int] = {}
    i = 0
    while i < len(lines):
        n, head = lines[i]
        if not head:
            i += 1
            continue
        parts = head.split()
        where = f"images.txt line {n}"
        if len(parts) < 10:
            raise InvalidSource(f"{where}: expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME")
        vals = [number(v, where) for v in parts[1:9]]
        q, t, cam = np.array(vals[:4]), np.array(vals[4:7]), int(vals[7])
        name = " ".join(parts[9:])
        if cam not in cams:
            raise InvalidSource(f"{where}: camera {cam} not in cameras.txt")
        if not (photos / name).is_file():
            raise InvalidSource(f"{where}: image {name!r} not found in {photos}")
        R = matrix_from_quaternion(q / np.linalg.norm(q))
        image_id = int(parts[0])
        index_of[image_id] = len(images)
        images.append(
            SourceImage(
                name=name,
                path=photos / name,
                position=-R.T @ t,
                orientation=quaternion_from_matrix(R.T),
                intrinsics=cams[cam].copy(),
                sequence=len(images) + 1,
            )
        )
        pts_line = lines[i + 1][1] if i + 1 < len(lines) else ""
        flat = [number(v, f"images.txt line {n + 1}") for v in pts_line.split()]
        points2d[image_id] = np.array(flat, np.float64).reshape(-1, 3)
        i += 2
    if not images:
        raise InvalidSource(f"{d / 'images.txt'}: no images")
    xyz: list[list[float]] = []
    obs_point: list[int] = []
    obs_image: list[int] = []
    obs_xy: list[np.ndarray] = []
    for n, line in _lines(d / "points3D.txt"):
        if not line:
            continue
        parts = line.split()
        where = f"points3D.txt line {n}"
        vals = [number(v, where) for v in parts[1:]]
        if len(vals) < 7 or (len(vals) - 7) % 2:
            raise InvalidSource(f"{where}: expected ID X Y Z R G B ERROR (IMAGE_ID IDX)...")
        p = len(xyz)
        xyz.append(vals[:3])
        for img, idx in zip(vals[7::2], vals[8::2], strict=True):
            pts = points2d.get(int(img))
            if pts is None or not 0 <= int(idx) < len(pts):
                raise InvalidSource(f"{where}: track entry ({int(img)}, {int(idx)}) unknown")
            obs_point.append(p)
            obs_image.append(index_of[int(img)])
            obs_xy.append(pts[int(idx), :2] - 0.5)
    return sfm_source(images, xyz, obs_point, obs_image, obs_xy, root.name)
