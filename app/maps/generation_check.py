"""Checks a generation must pass before it is served: its file table, shapes, counts, dims.

``check_file_table`` refuses a manifest that does not checksum every file of its base
generation (an empty ``files`` table would otherwise skip verification altogether).
``check_generation`` compares what the manifest says (``dim``, the SURF settings) with the
arrays' own headers and with each other (one row per image, one per descriptor, one per 3D
point, one per observation) and with the FAISS index. All of it reads array headers and a
few small arrays: it costs milliseconds. Every error names the file it is about.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from app.errors import MapError
from app.maps.generation import (
    CODE_ARRAYS,
    GEN_ARRAYS,
    GLOBAL_ARRAYS,
    INDEX_FILE,
    MANIFEST,
    POSE_ARRAYS,
    TWO_STAGE,
    stored_arrays,
)

BASE_NAME = re.compile(r"gen-\d{6,}")
CRC = re.compile(r"[0-9a-f]{8}")

# (array, expected trailing shape with "D" for the descriptor length, dtype, length key)
LAYOUT: dict[str, tuple[tuple[Any, ...], str, str]] = {
    "image_ids": ((), "int64", "M"),
    "offsets": ((), "int64", "M+1"),
    "histograms": ((256,), "float32", "M"),
    "descriptors": (("D",), "float32", "N"),
    "kp_xy": ((2,), "float32", "N"),
    "kp_size": ((), "float32", "N"),
    "kp_angle": ((), "float32", "N"),
    "kp_response": ((), "float32", "N"),
    "kp_octave": ((), "int32", "N"),
    "desc_laplacian": ((), "int8", "N"),
    "point_descriptors": (("D",), "float32", "P"),
    "points3d": ((3,), "float64", "P"),
    "obs_point": ((), "int64", "O"),
    "obs_image": ((), "int64", "O"),
    "obs_xy": ((2,), "float32", "O"),
}
assert set(LAYOUT) == set(GEN_ARRAYS)

# The pose points of version-2 generations (app.maps.pose_points), checked the same way.
POSE_LAYOUT: dict[str, tuple[tuple[Any, ...], str, str]] = {
    "pose_points3d": ((3,), "float64", "P2"),
    "pose_point_descriptors": (("D",), "float32", "P2"),
    "pose_obs_point": ((), "int64", "O2"),
    "pose_obs_image": ((), "int64", "O2"),
    "pose_obs_kp": ((), "int32", "O2"),
}
assert set(POSE_LAYOUT) == set(POSE_ARRAYS)

# The whole-image descriptors of version-4 generations (app.describe.global_desc): "H" is the HOG
# length, "K" the vocabulary size, "V" = K * D the VLAD length.
GLOBAL_LAYOUT: dict[str, tuple[tuple[Any, ...], str, str]] = {
    "global_hog": (("H",), "float32", "M"),
    "vlad_words": (("D",), "float32", "K"),
    "global_vlad": (("V",), "float32", "M"),
}
assert set(GLOBAL_LAYOUT) == set(GLOBAL_ARRAYS)

# The first stage of a two-stage generation (app.maps.global_index): "G" = V + H, "C" the
# code length.
CODE_LAYOUT: dict[str, tuple[tuple[Any, ...], str, str]] = {
    "global_mean": ((), "float32", "G"),
    "global_axes": (("C",), "float32", "G"),
    "global_codes": (("C",), "float16", "M"),
}
assert set(CODE_LAYOUT) == set(CODE_ARRAYS)


def generation_arrays(manifest: dict[str, Any]) -> tuple[str, ...]:
    """The arrays (.npy files) the manifest's base generation keeps, by its format version
    and index kind (``app.maps.generation.stored_arrays``)."""
    index = manifest.get("index")
    kind = str(index.get("kind")) if isinstance(index, dict) else ""
    version = manifest.get("version", 1)
    return stored_arrays(version if isinstance(version, int) else 1, kind)


def generation_files(manifest: dict[str, Any]) -> list[str]:
    """Every file of the manifest's base generation, relative to the map directory."""
    base = manifest["base"]
    names = generation_arrays(manifest)
    return [f"{base}/{name}.npy" for name in names] + [f"{base}/{INDEX_FILE}"]


def descriptor_length(extract: dict[str, Any]) -> int:
    """64, or 128 for SURF's extended descriptor (Bay et al. 2008, section 4.1)."""
    return 128 if extract.get("extended") else 64


def check_file_table(map_dir: Path, manifest: dict[str, Any]) -> None:
    """Raise MapError unless the manifest names a proper base folder and lists a size and a
    CRC-32 for every file in it, and nothing outside it."""
    path = Path(map_dir) / MANIFEST
    base = manifest["base"]
    if not isinstance(base, str) or not BASE_NAME.fullmatch(base):
        raise MapError(f"{path}: base {base!r} is not a generation folder (gen-NNNNNN)")
    files = manifest["files"]
    if not isinstance(files, dict):
        raise MapError(f"{path}: 'files' must map file names to sizes and checksums")
    wanted = generation_files(manifest)
    unlisted = [rel for rel in wanted if rel not in files]
    if unlisted:
        raise MapError(
            f"{path}: no checksum for {Path(map_dir) / unlisted[0]} ({len(unlisted)} of "
            f"{len(wanted)} generation files unlisted); a map is served only with every file "
            "checksummed: rebuild it with `python -m app map rebuild`"
        )
    for rel, want in files.items():
        if rel not in wanted:
            raise MapError(f"{path}: lists {rel!r}, which is not a file of generation {base}")
        ok = (
            isinstance(want, dict)
            and isinstance(want.get("size"), int)
            and isinstance(want.get("crc32"), str)
            and CRC.fullmatch(want["crc32"])
        )
        if not ok:
            raise MapError(f"{path}: entry of {rel} needs an integer size and an 8-hex crc32")


def check_generation(
    map_dir: Path, manifest: dict[str, Any], arrays: dict[str, np.ndarray], index: Any
) -> None:
    """Raise MapError naming the file when shapes, dtypes, counts or dims disagree."""
    folder = Path(map_dir) / manifest["base"]
    dim = manifest["dim"]
    want = descriptor_length(manifest["extract"])
    if dim != want:
        raise MapError(
            f"{Path(map_dir) / MANIFEST}: dim {dim!r}, but its SURF settings (extended="
            f"{bool(manifest['extract'].get('extended'))}) give {want}-D descriptors; "
            "rebuild the map"
        )
    n_images = len(arrays["image_ids"])
    sizes = {
        "M": n_images,
        "M+1": n_images + 1,
        "N": len(arrays["descriptors"]),
        "P": len(arrays["points3d"]),
        "O": len(arrays["obs_point"]),
    }
    layout = dict(LAYOUT)
    if "pose_points3d" in arrays:
        layout.update(POSE_LAYOUT)
        sizes["P2"] = len(arrays["pose_points3d"])
        sizes["O2"] = len(arrays["pose_obs_point"])
    dims = {"D": dim}
    if "global_hog" in arrays:
        from app.describe.global_desc import HOG_DIM

        layout.update(GLOBAL_LAYOUT)
        sizes["K"] = len(arrays["vlad_words"])
        dims |= {"H": HOG_DIM, "V": sizes["K"] * dim}
    two_stage = manifest["index"].get("kind") == TWO_STAGE
    if two_stage:  # its descriptors stay on disk, in float16
        layout["descriptors"] = (("D",), "float16", "N")
        layout.update(CODE_LAYOUT)
        sizes["G"] = int(dims.get("V", 0)) + int(dims.get("H", 0))
        dims["C"] = int(arrays["global_axes"].shape[1]) if arrays["global_axes"].ndim == 2 else -1
    for name, (tail, dtype, length) in layout.items():
        a = arrays[name]
        shape = (sizes[length], *(dims.get(t, t) if isinstance(t, str) else t for t in tail))
        if a.shape != shape or a.dtype != np.dtype(dtype):
            raise MapError(
                f"{folder / (name + '.npy')}: {a.dtype} {a.shape}, expected {dtype} {shape} "
                f"(dim {dim}, {n_images} images, {sizes['N']} descriptors); rebuild the map"
            )
    offsets = np.asarray(arrays["offsets"])
    if offsets[0] != 0 or offsets[-1] != sizes["N"] or np.any(np.diff(offsets) < 0):
        raise MapError(
            f"{folder / 'offsets.npy'}: must rise from 0 to {sizes['N']} (the descriptors); "
            "rebuild the map"
        )
    if len(np.unique(arrays["image_ids"])) != n_images:
        raise MapError(f"{folder / 'image_ids.npy'}: an image id repeats; rebuild the map")
    obs_image, obs_point = np.asarray(arrays["obs_image"]), np.asarray(arrays["obs_point"])
    if len(obs_point) and (
        np.any(np.diff(obs_image) < 0) or obs_point.min() < 0 or obs_point.max() >= sizes["P"]
    ):
        raise MapError(
            f"{folder}: observations must be sorted by image and name one of the "
            f"{sizes['P']} points (obs_image.npy, obs_point.npy); rebuild the map"
        )
    pose_point = np.asarray(arrays.get("pose_obs_point", np.zeros(0, np.int64)))
    if len(pose_point) and (pose_point.min() < 0 or pose_point.max() >= sizes["P2"]):
        raise MapError(
            f"{folder / 'pose_obs_point.npy'}: names a point outside the {sizes['P2']} of "
            "pose_points3d.npy; rebuild the map"
        )
    if two_stage:
        if int(index.d) != dims["C"] or int(index.ntotal) != n_images:
            raise MapError(
                f"{folder / INDEX_FILE}: FAISS index of {index.ntotal} x {index.d}-D codes, "
                f"the generation has {n_images} references of {dims['C']}-D codes; rebuild "
                "the map"
            )
    elif int(index.d) != dim or int(index.ntotal) != sizes["N"]:
        raise MapError(
            f"{folder / INDEX_FILE}: FAISS index of {index.ntotal} x {index.d}-D vectors, "
            f"the generation has {sizes['N']} x {dim}-D descriptors; rebuild the map"
        )
