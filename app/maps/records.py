"""Helpers of map writing: per-image records and feature files, names, manifests, clean-up."""

from __future__ import annotations

import io
import logging
import math
import shutil
import unicodedata
import uuid
from collections.abc import Iterable
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np

from app.describe.config import ExtractConfig
from app.describe.extract import ImageFeatures
from app.describe.orientation import file_orientation, upright
from app.errors import InvalidImage, InvalidSource
from app.maps import db
from app.maps import index as fx
from app.maps.generation import FORMAT, VERSION, bytes_digest
from app.maps.model import ImageRecord

log = logging.getLogger(__name__)

# A name's components become file names under images/, written through a temp file
# ".NAME.tmpPID" (atomic_write_bytes): 255 bytes (NAME_MAX of ext4, xfs, btrfs, APFS, NTFS)
# less the 12 bytes the temp name adds.
MAX_COMPONENT_BYTES = 243
MAX_NAME_BYTES = 1024  # the whole relative path, well inside PATH_MAX with the map's folder
BUILDING_PREFIX = ".building-"  # a generation being written outside the write lock


def normalise_name(name: str) -> str:
    """The one spelling of a reference name: NFC, '/'-separated, no empty or '.' parts.

    Two names that differ only by './', a trailing or doubled '/', or Unicode composition
    normalise to the same string (and so are the same reference); ``name_key`` also folds
    case, for file systems that do. Raises InvalidSource saying what is wrong with a name
    that cannot be a file below ``images/``: empty, '..', a part starting with '.', control
    characters or backslashes, a part longer than MAX_COMPONENT_BYTES bytes in UTF-8.
    """
    if not isinstance(name, str):
        raise InvalidSource(f"image name must be text, got {type(name).__name__}")
    text = unicodedata.normalize("NFC", name)
    name = name if len(name) <= 60 else name[:57] + "..."  # as shown in messages
    bad = sorted({c for c in text if unicodedata.category(c) in ("Cc", "Cf", "Cs") or c == "\\"})
    if bad:
        raise InvalidSource(
            f"image name {name!r} contains {', '.join(repr(c) for c in bad)}; use letters, "
            "digits and punctuation, with '/' between folders"
        )
    parts = [p for p in text.split("/") if p not in ("", ".")]
    if not parts:
        raise InvalidSource(f"image name {name!r} names no file; give a file name like 'gate.jpg'")
    for part in parts:
        if part == "..":
            raise InvalidSource(f"image name {name!r} must not contain '..'")
        if part.startswith("."):
            raise InvalidSource(f"image name {name!r}: part {part!r} must not start with '.'")
        if part != part.strip():
            raise InvalidSource(
                f"image name {name!r}: part {part!r} must not start or end with white space"
            )
        size = len(part.encode("utf-8"))
        if size > MAX_COMPONENT_BYTES:
            raise InvalidSource(
                f"image name {name!r}: a part is {size} bytes in UTF-8, above "
                f"the {MAX_COMPONENT_BYTES} a file name may have; use a shorter name"
            )
    out = "/".join(parts)
    if len(out.encode("utf-8")) > MAX_NAME_BYTES:
        raise InvalidSource(
            f"image name is {len(out.encode('utf-8'))} bytes in UTF-8, above {MAX_NAME_BYTES}"
        )
    return out


def name_key(name: str) -> str:
    """What two names must not share: the normalised name, case-folded (lenient, no errors:
    it is also applied to names already in a map)."""
    text = unicodedata.normalize("NFC", name)
    return "/".join(p for p in text.split("/") if p not in ("", ".")).casefold()


def name_clash(name: str, existing: Iterable[str]) -> str | None:
    """The existing name that ``name`` (normalised) would share a file or folder with."""
    key = name_key(name)
    prefixes = {"/".join(key.split("/")[:i]) for i in range(1, key.count("/") + 1)}
    for other in existing:
        okey = name_key(other)
        if (
            okey == key
            or okey in prefixes
            or key.startswith(okey + "/")
            or okey.startswith(key + "/")
        ):
            return other
    return None


class Named(Protocol):
    """A stored image's id and name (a row or a record)."""

    @property
    def id(self) -> int: ...
    @property
    def name(self) -> str: ...


def refuse_clash(name: str, rows: Iterable[Named], map_name: str) -> None:
    """InvalidSource when ``name`` is taken in a map of ``rows``: the same name (already
    there, under which id) or one it would share a file or folder with."""
    by_name = {r.name: r for r in rows}
    clash = name_clash(name, by_name)
    if clash is None:
        return
    if name_key(clash) == name_key(name):
        raise InvalidSource(
            f"a reference named {clash!r} already exists in map {map_name!r} (id "
            f"{by_name[clash].id})"
            + (f", the same file as {name!r}" if clash != name else "")
            + "; send another name, or delete that reference first"
        )
    raise InvalidSource(
        f"image {name!r} would share its file with {clash!r}, already in map "
        f"{map_name!r}; choose another name"
    )


def unit_quaternion(q: Any, name: str) -> np.ndarray | None:
    """(4,) float64 unit quaternion of four finite numbers, not all zero (None stays None).

    Scaled by its largest magnitude first, so that 1e308 components do not overflow to inf.
    """
    if q is None:
        return None
    arr = np.asarray(q, np.float64).reshape(-1)
    if arr.shape != (4,) or not np.all(np.isfinite(arr)):
        raise InvalidSource(f"image {name!r}: orientation must be 4 finite numbers, got {q}")
    big = float(np.max(np.abs(arr)))
    if big == 0.0:
        raise InvalidSource(f"image {name!r}: orientation quaternion must not be zero")
    arr = arr / big
    return arr / math.sqrt(float(arr @ arr))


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


def cleanup(map_dir: Path, keep: str, keep_features: Iterable[int] = ()) -> None:
    """Remove generations other than ``keep`` and the feature files of images now in the
    base (those of ``keep_features``, images added after the base, stay)."""
    for p in map_dir.glob("gen-*"):
        if p.name != keep and p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
    kept = {f"{int(i):08d}.npz" for i in keep_features}
    features = map_dir / "features"
    if not kept:
        shutil.rmtree(features, ignore_errors=True)
        return
    for p in features.glob("*"):
        if p.name not in kept:
            p.unlink(missing_ok=True)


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
    """(encoded bytes to store, (H, W) uint8 grey turned upright by the file's EXIF
    orientation, name) of a path, encoded bytes or array."""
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
    name = normalise_name(name or f"added-{uuid.uuid4().hex[:12]}.png")
    if arr is None:
        raise InvalidSource(f"image {name!r} cannot be decoded as an image")
    gray = np.ascontiguousarray(to_gray(arr))
    if isinstance(image, (str, Path, bytes)):  # a file's EXIF orientation, as read_gray
        gray = upright(gray, file_orientation(data))
    return data, gray, name


def record_of(row: db.ImageRow, n_keypoints: int) -> ImageRecord:
    q = None if row.qw is None else np.array([row.qw, row.qx, row.qy, row.qz], np.float64)
    k = None if row.fx is None else np.array([row.fx, row.fy, row.cx, row.cy], np.float64)
    return ImageRecord(
        id=row.id,
        name=row.name,
        label=row.label,
        position=np.array([row.x, row.y, row.z], np.float64),
        orientation=q,
        intrinsics=k,
        sequence=row.sequence,
        round=row.round,
        n_keypoints=n_keypoints,
        width=row.width,
        height=row.height,
    )
