"""Importer: a Bundler ``bundle.out`` (v0.3) with its ``list.txt``.

Bundler's camera looks down -z with y up (X_cam = R X + t); ours is OpenCV's (z forward,
y down), so R_opencv = diag(1, -1, -1) R, the centre is -R^T t and the orientation R_opencv^T.
Bundler image coordinates are relative to the image centre with y up; in OpenCV pixels
u = (w - 1) / 2 + x, v = (h - 1) / 2 - y. Cameras with focal length 0 were not reconstructed
and are skipped. ``bundle.out`` may sit in ``DIR`` or ``DIR/bundle``; ``list.txt`` paths are
relative to ``DIR``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from app.errors import InvalidSource
from app.maps.importers.common import number, sfm_source
from app.maps.model import MapSource, SourceImage
from app.rotations import quaternion_from_matrix

FLIP = np.diag([1.0, -1.0, -1.0])


def bundle_file(root: Path) -> Path | None:
    for p in (root / "bundle.out", root / "bundle" / "bundle.out"):
        if p.is_file():
            return p
    return None


def _image_size(path: Path) -> tuple[int, int]:
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            return im.size
    except (OSError, UnidentifiedImageError) as exc:
        raise InvalidSource(f"image {path.name!r} ({path}) cannot be read as an image") from exc


def load(root: Path | str) -> MapSource:
    """Read a Bundler source (see module docstring)."""
    root = Path(root)
    bundle = bundle_file(root)
    if bundle is None:
        raise InvalidSource(f"{root}: no bundle.out found (nor bundle/bundle.out)")
    listing = root / "list.txt"
    if not listing.is_file():
        raise InvalidSource(f"{listing}: image list not found (one image path per camera)")
    names = [ln.split()[0] for ln in listing.read_text().splitlines() if ln.strip()]
    tokens: list[tuple[int, str]] = []
    for n, line in enumerate(bundle.read_text().splitlines(), 1):
        if not line.lstrip().startswith("#"):
            tokens += [(n, t) for t in line.split()]
    pos = 0

    def take(k: int) -> list[float]:
        nonlocal pos
        if pos + k > len(tokens):
            raise InvalidSource(f"{bundle.name}: file ends early (truncated?)")
        vals = [number(t, f"{bundle.name} line {n}") for n, t in tokens[pos : pos + k]]
        pos += k
        return vals

    n_cams, n_pts = (int(v) for v in take(2))
    if n_cams != len(names):
        raise InvalidSource(f"{bundle.name}: {n_cams} cameras but {listing.name} has {len(names)}")
    images: list[SourceImage] = []
    index_of: dict[int, int] = {}
    sizes: dict[int, tuple[int, int]] = {}
    for c in range(n_cams):
        f, _k1, _k2 = take(3)
        R = np.array(take(9)).reshape(3, 3)
        t = np.array(take(3))
        if f == 0:
            continue
        path = root / names[c]
        if not path.is_file():
            raise InvalidSource(f"{listing.name} line {c + 1}: image {names[c]!r} not found")
        w, h = sizes[c] = _image_size(path)
        Rcv = FLIP @ R
        index_of[c] = len(images)
        images.append(
            SourceImage(
                name=names[c],
                path=path,
                position=-R.T @ t,
                orientation=quaternion_from_matrix(Rcv.T),
                intrinsics=np.array([f, f, (w - 1) / 2, (h - 1) / 2]),
                sequence=c + 1,
            )
        )
    xyz, obs_point, obs_image, obs_xy = [], [], [], []
    for p in range(n_pts):
        xyz.append(take(3))
        take(3)  # colour
        (k,) = take(1)
        for _ in range(int(k)):
            cam, _key, x, y = take(4)
            if int(cam) not in index_of:
                continue
            w, h = sizes[int(cam)]
            obs_point.append(p)
            obs_image.append(index_of[int(cam)])
            obs_xy.append([(w - 1) / 2 + x, (h - 1) / 2 - y])
    if not images:
        raise InvalidSource(f"{bundle}: no reconstructed cameras")
    return sfm_source(images, xyz, obs_point, obs_image, obs_xy, root.name)
