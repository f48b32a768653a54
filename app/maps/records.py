"""Helpers of map writing: per-image records and feature files, manifests, clean-up."""

from __future__ import annotations

import io
import shutil
import uuid
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from app.errors import InvalidImage, InvalidSource
from app.maps import db
from app.maps import index as fx
from app.maps.extract import ExtractConfig, ImageFeatures
from app.maps.generation import FORMAT, VERSION, bytes_digest


def gen_name(generation: int) -> str:
    return f"gen-{generation:06d}"


def feature_bytes(f: ImageFeatures) -> bytes:
    buf = io.BytesIO()
    arrays: dict[str, Any] = {**f.arrays(), "shape": np.array([f.height, f.width], np.int64)}
    np.savez(buf, **arrays)
    return buf.getvalue()


def new_manifest(
    name: str,
    generation: int,
    config: ExtractConfig,
    spec: fx.IndexSpec,
    dim: int,
    files: dict[str, Any],
    meta: dict[str, Any],
) -> dict[str, Any]:
    return {
        "format": FORMAT,
        "version": VERSION,
        "name": name,
        "generation": generation,
        "base": gen_name(generation),
        "files": files,
        "delta_images": [],
        "removed_images": [],
        "extract": config.to_json(),
        "index": spec.to_json(),
        "dim": dim,
        "meta": meta,
    }


def cleanup(map_dir: Path, keep: str) -> None:
    """Remove generations other than ``keep`` and feature files now inside the base."""
    for p in map_dir.glob("gen-*"):
        if p.name != keep and p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
    shutil.rmtree(map_dir / "features", ignore_errors=True)


def make_row(
    name: str,
    label: str,
    pos: np.ndarray,
    q: np.ndarray | None,
    k: np.ndarray | None,
    sequence: int,
    round: int,
    shape: tuple[int, ...],
    fbytes: bytes,
) -> db.ImageRow:
    qq: list[float | None] = [None] * 4 if q is None else [float(v) for v in q]
    kk: list[float | None] = [None] * 4 if k is None else [float(v) for v in k]
    fh = bytes_digest(fbytes)
    return db.ImageRow(
        id=0,
        name=name,
        label=str(label),
        x=float(pos[0]),
        y=float(pos[1]),
        z=float(pos[2]),
        qw=qq[0],
        qx=qq[1],
        qy=qq[2],
        qz=qq[3],
        fx=kk[0],
        fy=kk[1],
        cx=kk[2],
        cy=kk[3],
        sequence=int(sequence),
        round=int(round),
        width=int(shape[1]),
        height=int(shape[0]),
        image_file=f"images/{name}",
        features_hash=fh,
        row_hash="",
    )


def image_input(image: Any, name: str | None) -> tuple[bytes, np.ndarray, str]:
    """(encoded bytes to store, (H, W) uint8 grey, name) of a path, encoded bytes or array."""
    from app.features import to_gray

    if isinstance(image, (str, Path)):
        p = Path(image)
        if not p.is_file():
            raise InvalidSource(f"image {p.name!r} not found at {p}")
        data, name = p.read_bytes(), name or p.name
        arr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    elif isinstance(image, bytes):
        data = image
        arr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    else:
        arr = np.asarray(image)
        ok, enc = cv2.imencode(".png", arr)
        if not ok:
            raise InvalidImage(f"array of shape {arr.shape} {arr.dtype} cannot be saved as PNG")
        data = enc.tobytes()
    name = name or f"added-{uuid.uuid4().hex[:12]}.png"
    if arr is None:
        raise InvalidSource(f"image {name!r} cannot be decoded as an image")
    if Path(name).is_absolute() or ".." in Path(name).parts:
        raise InvalidSource(f"image name {name!r} must not contain '..'")
    return data, np.ascontiguousarray(to_gray(arr)), name
