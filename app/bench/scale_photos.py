"""The distractor photos of ``bench scale``: real and synthetic photos of other places, cut
into more views, with thumbnails among them, as a map of several cameras has.

Each distractor photo yields its whole view (at most ``FULL_WIDTH`` pixels wide), its four
quarter tiles, and for photos wider than ``NINE_TILES_FROM`` also its nine tiles (each a photo
of part of that place), and a ``THUMB_WIDTH``-pixel thumbnail of each of those: half the
distractors are thumbnails, as when a map mixes a robot's camera with a web gallery (the case
that once shrank a map's working width to 64 px). Views are interleaved photo by photo, so
the first N of them mix every source.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from app.maps.model import MapSource, SourceImage

FULL_WIDTH = 960
NINE_TILES_FROM = 2000  # Strecha's 3072-pixel photos: nine tiles of ~1000 px each
THUMB_WIDTH = 96
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
# Distractors stand along a line of their own, one map unit apart as the walk's frames are
# (x = frame index 0..99), from x = FIRST_X on: none is ever within a place's tolerance of a
# query's truth, and the map's reference spacing stays the walk's.
FIRST_X = 10_000.0


def _resized(img: np.ndarray, width: int) -> np.ndarray:
    h, w = img.shape[:2]
    if w <= width:
        return img
    return cv2.resize(img, (width, max(1, round(h * width / w))), interpolation=cv2.INTER_AREA)


def _tiles(img: np.ndarray, n: int) -> list[np.ndarray]:
    h, w = img.shape[:2]
    ys = np.linspace(0, h, n + 1).astype(int)
    xs = np.linspace(0, w, n + 1).astype(int)
    return [img[ys[i] : ys[i + 1], xs[j] : xs[j + 1]] for i in range(n) for j in range(n)]


def photo_views(img: np.ndarray) -> list[np.ndarray]:
    """The views one distractor photo yields (module docstring), thumbnails last."""
    views = [_resized(img, FULL_WIDTH)] + [_resized(t, FULL_WIDTH) for t in _tiles(img, 2)]
    if img.shape[1] >= NINE_TILES_FROM:
        views += [_resized(t, FULL_WIDTH) for t in _tiles(img, 3)]
    return views + [_resized(v, THUMB_WIDTH) for v in views]


def image_files(folders: Sequence[Path]) -> list[Path]:
    """Every image under the folders, sorted within each."""
    out: list[Path] = []
    for folder in folders:
        out += sorted(p for p in Path(folder).rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
    return out


def write_distractors(folders: Sequence[Path], out: Path, count: int) -> MapSource:
    """Up to ``count`` distractor views of the photos under ``folders``, written as PNG into
    ``out`` (reused when already there), as a map source placed far from everything."""
    out.mkdir(parents=True, exist_ok=True)
    per_photo: list[list[Path]] = []
    for n, path in enumerate(image_files(folders)):
        names = sorted(out.glob(f"d{n:05d}_*.png"))
        if not names:
            img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            if img is None:
                continue
            for v, view in enumerate(photo_views(img)):
                name = out / f"d{n:05d}_{v:02d}.png"
                cv2.imwrite(str(name), view)
                names.append(name)
        per_photo.append(names)
    ordered = [p for v in range(max(map(len, per_photo), default=0)) for ps in per_photo
               if v < len(ps) for p in [ps[v]]]  # fmt: skip
    images = tuple(
        SourceImage(p.name, p, np.array([FIRST_X + i, 0.0, 0.0]), label="distractor")
        for i, p in enumerate(ordered[:count])
    )
    return MapSource(images=images, name="distractors")
