"""Helpers shared by the importers: number parsing that names the bad cell, intrinsics files,
and the MapSource of an SfM model read into lists."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from app.errors import InvalidSource
from app.maps.model import MapSource, SourceImage

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm", ".webp")


def number(text: str, where: str) -> float:
    """float(text), or InvalidSource naming the file, line and column."""
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise InvalidSource(f"{where}: {text!r} is not a number") from None
    if not np.isfinite(value):
        raise InvalidSource(f"{where}: {text!r} is not a finite number")
    return value


def image_dir(root: Path) -> Path:
    """``root/images`` when it exists, else ``root`` itself."""
    sub = root / "images"
    return sub if sub.is_dir() else root


def read_cameras_json(root: Path) -> tuple[np.ndarray | None, dict[str, dict[str, Any]]]:
    """(shared intrinsics (4,) fx, fy, cx, cy or None, per-name entries) of cameras.json."""
    path = root / "cameras.json"
    if not path.is_file():
        return None, {}
    try:
        doc = json.loads(path.read_text())
        k = None
        if all(key in doc for key in ("fx", "fy", "cx", "cy")):
            k = np.array([float(doc[key]) for key in ("fx", "fy", "cx", "cy")], np.float64)
        per = {str(e["name"]): e for e in doc.get("images", []) if "name" in e}
    except (ValueError, TypeError, KeyError) as exc:
        raise InvalidSource(f"{path}: unreadable camera file ({exc})") from exc
    return k, per


def sfm_source(
    images: list[SourceImage],
    xyz: list[Any],
    obs_point: list[int],
    obs_image: list[int],
    obs_xy: list[Any],
    name: str,
) -> MapSource:
    """MapSource of photos and 3D points read as lists (COLMAP, Bundler): points (P, 3)
    float64, observations aligned (O,) int64, (O,) int64 and (O, 2) float32 OpenCV pixels."""
    return MapSource(
        images=tuple(images),
        points3d=np.array(xyz, np.float64).reshape(-1, 3),
        obs_point=np.array(obs_point, np.int64),
        obs_image=np.array(obs_image, np.int64),
        obs_xy=np.array(obs_xy, np.float32).reshape(-1, 2),
        name=name,
    )
