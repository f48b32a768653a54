"""On-disk generations of a map: consolidated arrays + FAISS index, checksummed, atomically swapped.

A generation directory ``gen-NNNNNN/`` holds (all .npy, aligned as documented in
index/README.md) the keypoints of every image it covers, their histograms, the 3D points' mean
descriptors, the pose points (from format version 2) and ``faiss.index``, which also holds
the descriptors (from format version 3: exact and HNSW indexes keep every vector as it is, in
id order, so ``descriptors.npy`` would be the same bytes again; it is written only beside an
IVF index). ``stored_arrays`` is the one list of which arrays a version keeps.
``manifest.json`` names the current base generation, lists every file's size and CRC-32, and
the images added since (whose features live in per-image files until the next compaction).
Files are written to a temp name, fsynced and ``os.replace``d, so a crash leaves either the
old or the new manifest.
"""

from __future__ import annotations

import json
import os
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from app.errors import MapError
from app.maps.index import TWO_STAGE, VECTOR_KINDS

FORMAT = "vpr-map"
# 2: the generation also holds the pose points (app.maps.pose_points);
# 3: and the descriptors are stored once, in faiss.index, where it keeps them as they are;
# 4: and the whole-image descriptors (app.describe.global_desc).
VERSION = 4
READABLE_VERSIONS = (1, 2, 3, 4)
MANIFEST = "manifest.json"
GEN_ARRAYS = (
    "image_ids",  # (M,) int64 image ids covered, in storage order
    "offsets",  # (M + 1,) int64 start of each image's descriptors
    "histograms",  # (M, 256) float32
    "descriptors",  # (N, D) float32 (from version 3 in faiss.index, unless IVF)
    "kp_xy",  # (N, 2) float32
    "kp_size",  # (N,) float32
    "kp_angle",  # (N,) float32
    "kp_response",  # (N,) float32
    "kp_octave",  # (N,) int32
    "desc_laplacian",  # (N,) int8
    "point_descriptors",  # (P, D) float32, NaN rows for points seen by no keypoint
    "points3d",  # (P, 3) float64 (mirror of the SQLite points table)
    "obs_point",  # (O,) int64 index into points3d, sorted by (image id, point)
    "obs_image",  # (O,) int64 image id
    "obs_xy",  # (O, 2) float32 OpenCV pixels
)
INDEX_FILE = "faiss.index"
IN_INDEX = "descriptors"  # the array faiss.index may hold instead of a .npy file
# Arrays of version-2 generations, absent from version 1 (app.maps.pose_points reads them).
POSE_ARRAYS = (
    "pose_points3d",  # (P, 3) float64
    "pose_point_descriptors",  # (P, D) float32, unit rows
    "pose_obs_point",  # (O,) int64 index into pose_points3d; sorted by (image id, point)
    "pose_obs_image",  # (O,) int64 image id
    "pose_obs_kp",  # (O,) int32 keypoint index in that image's features
)
# Arrays of version-4 generations (app.describe.global_desc), rows aligned with image_ids.
GLOBAL_ARRAYS = (
    "global_hog",  # (M, 3780) float32 unit rows: HOG of each photo's thumbnail
    "vlad_words",  # (K, D) float32 VLAD vocabulary (K = 0: too few descriptors to learn it)
    "global_vlad",  # (M, K * D) float32 unit rows
)
# Arrays of a two-stage generation (index kind "two-stage", app.maps.global_index): its
# faiss.index searches these codes, one per reference; descriptors.npy is float16 there.
CODE_ARRAYS = (
    "global_mean",  # (G,) float32, G = K * D + 3780: the mean joined VLAD + HOG
    "global_axes",  # (G, d) float32 PCA axes
    "global_codes",  # (M, d) float16 unit rows, row i = image_ids[i]
)


def stored_arrays(version: int, index_kind: str) -> tuple[str, ...]:
    """The arrays a generation of format ``version`` over an ``index_kind`` index keeps as
    .npy files: GEN_ARRAYS (from version 3 without the descriptors when the index holds them
    as they are), then POSE_ARRAYS from version 2, then GLOBAL_ARRAYS from version 4."""
    in_index = version >= 3 and index_kind in VECTOR_KINDS
    names = tuple(a for a in GEN_ARRAYS if not (in_index and a == IN_INDEX))
    codes = CODE_ARRAYS if index_kind == TWO_STAGE else ()
    return (
        names
        + (POSE_ARRAYS if version >= 2 else ())
        + (GLOBAL_ARRAYS if version >= 4 else ())
        + codes
    )


def file_digest(path: Path) -> str:
    """CRC-32 of a file as 8 hex digits: catches truncation and edits, and reads ~2 GB/s."""
    crc = 0
    with open(path, "rb") as f:
        while chunk := f.read(1 << 24):
            crc = zlib.crc32(chunk, crc)
    return f"{crc:08x}"


def bytes_digest(data: bytes) -> str:
    """The ``file_digest`` of a file holding ``data``."""
    return f"{zlib.crc32(data):08x}"


def fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via temp file + fsync + os.replace (+ fsync of the folder)."""
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)  # a full disk keeps no half-written file
        raise
    fsync_dir(path.parent)


def save_array(path: Path, array: np.ndarray) -> None:
    with open(path, "wb") as f:
        np.save(f, np.ascontiguousarray(array), allow_pickle=False)
        f.flush()
        os.fsync(f.fileno())


def describe_files(map_dir: Path, rel_paths: list[str]) -> dict[str, dict[str, Any]]:
    """{relative path: {"size": bytes, "crc32": hex}} of files of a generation."""
    out = {}
    for rel in rel_paths:
        p = map_dir / rel
        out[rel] = {"size": p.stat().st_size, "crc32": file_digest(p)}
    return out


def verify_files(
    map_dir: Path, files: dict[str, dict[str, Any]], skip_crc: tuple[str, ...] = ()
) -> None:
    """Raise MapError naming the first missing, truncated or altered file (the files of
    ``skip_crc`` are checked by size only)."""
    for rel, want in files.items():
        p = map_dir / rel
        if not p.is_file():
            raise MapError(f"{p}: file missing (listed in {MANIFEST}); rebuild the map")
        size = p.stat().st_size
        if size != want["size"]:
            raise MapError(
                f"{p}: size {size} bytes, manifest expects {want['size']} (truncated or "
                "replaced); restore it or rebuild the map"
            )
        if rel in skip_crc:
            continue
        found = file_digest(p)
        if found != want["crc32"]:
            raise MapError(
                f"{p}: crc32 {found}, manifest expects {want['crc32']} (file altered); "
                "restore it or rebuild the map"
            )


def write_manifest(map_dir: Path, manifest: dict[str, Any]) -> None:
    data = json.dumps(manifest, indent=1, sort_keys=True).encode()
    atomic_write_bytes(Path(map_dir) / MANIFEST, data)


def read_manifest(map_dir: Path) -> dict[str, Any]:
    path = Path(map_dir) / MANIFEST
    if not path.is_file():
        raise MapError(f"{path}: not found; {map_dir} is not a map (build one with `map build`)")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise MapError(f"{path}: unreadable JSON ({exc}); restore it or rebuild the map") from exc
    if manifest.get("format") != FORMAT:
        raise MapError(f"{path}: format {manifest.get('format')!r}, expected {FORMAT!r}")
    if manifest.get("version") not in READABLE_VERSIONS:
        raise MapError(
            f"{path}: format version {manifest.get('version')!r}, this build reads "
            f"{', '.join(map(str, READABLE_VERSIONS))}; rebuild the map with this version"
        )
    for key in ("generation", "base", "files", "extract", "index", "delta_images", "dim"):
        if key not in manifest:
            raise MapError(f"{path}: key {key!r} missing; rebuild the map")
    return manifest


def load_arrays(map_dir: Path, base: str, names: tuple[str, ...]) -> dict[str, np.ndarray]:
    """The arrays ``names`` of a generation, memory-mapped (read-only)."""
    out = {}
    for name in names:
        p = Path(map_dir) / base / f"{name}.npy"
        try:
            out[name] = np.load(p, mmap_mode="r", allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise MapError(f"{p}: unreadable array ({exc}); rebuild the map") from exc
    return out
