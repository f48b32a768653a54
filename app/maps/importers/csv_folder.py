"""Importer: a folder of photos plus ``poses.csv`` (name,label,x,y,z, optional qw,qx,qy,qz and
optional fx,fy,cx,cy).

Layout: ``DIR/poses.csv`` and the photos in ``DIR/images/`` (or ``DIR`` itself). A row's
fx,fy,cx,cy are its photo's intrinsics in OpenCV pixels of that photo; an optional
``DIR/cameras.json`` (fx, fy, cx, cy, and per-image sequence/round) gives the intrinsics of
rows without them. Rows keep the file's order; ``sequence`` is the row number unless
cameras.json says otherwise. A row with a quaternion and intrinsics has a full camera, and
``map build`` triangulates 3D points from such photos.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from app.errors import InvalidSource
from app.maps.importers.common import image_dir, number, read_cameras_json
from app.maps.model import MapSource, SourceImage

REQUIRED = ("name", "x", "y", "z")
QUAT = ("qw", "qx", "qy", "qz")
INTRINSICS = ("fx", "fy", "cx", "cy")
HEADER = "name,label,x,y,z[,qw,qx,qy,qz][,fx,fy,cx,cy]"
WHERE_PHOTOS = "the photos sit beside poses.csv or in an images/ folder beside it"


def read_poses(path: Path) -> list[dict[str, str]]:
    """Rows of a poses file as dicts; InvalidSource when it is missing or lacks columns.

    The first line must name the columns: a file without that header line is refused rather
    than read by position, since the header is what says which optional columns a row has
    (nine cells are a quaternion or intrinsics) and a misread camera would go unnoticed."""
    if not path.is_file():
        raise InvalidSource(f"{path}: poses file not found (its first line: {HEADER})")
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        cols = [c.strip() for c in reader.fieldnames or []]
        missing = [c for c in REQUIRED if c not in cols]
        if missing and _is_data_row(cols):
            raise InvalidSource(
                f"{path}: no header line; its first line {','.join(cols)!r} is a pose row. "
                f"Add the line naming the columns first: {HEADER} (intrinsics in pixels of "
                f"each photo; {WHERE_PHOTOS})"
            )
        if missing:
            raise InvalidSource(
                f"{path}: missing column(s) {', '.join(missing)}; found {cols}. "
                f"The first line names the columns: {HEADER}"
            )
        rows = [{(k or "").strip(): (v or "").strip() for k, v in r.items()} for r in reader]
    if not rows:
        raise InvalidSource(f"{path}: no pose rows")
    return rows


def _is_data_row(cells: list[str]) -> bool:
    """Whether a would-be header reads as a pose row: a name, a label, then x, y, z numbers
    (or a name then x, y, z)."""
    xyz = cells[1:4] if len(cells) == 4 else cells[2:5]
    if len(xyz) < 3:
        return False
    try:
        [float(c) for c in xyz]
    except ValueError:
        return False
    return True


def row_intrinsics(r: dict[str, str], where: str) -> np.ndarray | None:
    """(4,) fx, fy, cx, cy of a row, None when its four cells are empty or absent."""
    cells = [r.get(c, "") for c in INTRINSICS]
    if not any(cells):
        return None
    if not all(cells):
        missing = [c for c, v in zip(INTRINSICS, cells, strict=True) if not v]
        raise InvalidSource(f"{where}: intrinsics need all of fx,fy,cx,cy; {missing} empty")
    k = np.array(
        [number(v, f"{where}, column {c}") for c, v in zip(INTRINSICS, cells, strict=True)]
    )
    if k[0] <= 0 or k[1] <= 0:
        raise InvalidSource(f"{where}: focal lengths fx, fy must be > 0 pixels, got {k[:2]}")
    return k


def load(root: Path | str) -> MapSource:
    """Read a csv folder source (see module docstring)."""
    root = Path(root)
    if not root.is_dir():
        raise InvalidSource(f"{root}: source folder not found")
    poses = root / "poses.csv"
    rows = read_poses(poses)
    images = image_dir(root)
    k, per = read_cameras_json(root)
    out = []
    for n, r in enumerate(rows, start=2):  # line 1 is the header
        where = f"{poses.name} line {n}"
        name = r["name"]
        if not name:
            raise InvalidSource(f"{where}: empty image name")
        path = images / name
        if not path.is_file():
            raise InvalidSource(f"{where}: image {name!r} not found in {images} ({WHERE_PHOTOS})")
        pos = np.array([number(r[c], f"{where}, column {c}") for c in "xyz"], np.float64)
        q = None
        if all(r.get(c, "") for c in QUAT):
            q = np.array([number(r[c], f"{where}, column {c}") for c in QUAT], np.float64)
            norm = np.linalg.norm(q)
            if norm < 1e-9:
                raise InvalidSource(f"{where}: quaternion qw,qx,qy,qz is zero")
            q = q / norm
        extra = per.get(name, {})
        row_k = row_intrinsics(r, where)
        out.append(
            SourceImage(
                name=name,
                path=path,
                position=pos,
                label=r.get("label", ""),
                orientation=q,
                intrinsics=row_k if row_k is not None else (None if k is None else k.copy()),
                sequence=int(extra.get("sequence", n - 1)),
                round=int(extra.get("round", 0)),
            )
        )
    return MapSource(images=tuple(out), name=root.name)
