"""Fixtures of the map tests: maps in the older format versions 1, 2 and 3."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from app.maps import index as fx
from app.maps.generation import GLOBAL_ARRAYS, POSE_ARRAYS, describe_files


def as_version(map_dir: Path, version: int) -> Path:
    """Turn a map of this version into an older layout, as that version wrote it: 3 has no
    whole-image descriptors; 2 has descriptors.npy beside faiss.index too (the same vectors
    again), listed in the manifest's file table; 1 has that too, and no pose points."""
    manifest = json.loads((map_dir / "manifest.json").read_text())
    base = manifest["base"]
    if version < 4:
        for name in GLOBAL_ARRAYS:
            (map_dir / base / f"{name}.npy").unlink()
            del manifest["files"][f"{base}/{name}.npy"]
    if version < 3:
        index = fx.read_index(map_dir / base / "faiss.index")
        vectors = fx.stored_vectors(index)
        assert vectors is not None
        np.save(map_dir / base / "descriptors.npy", np.ascontiguousarray(vectors))
        manifest["files"].update(describe_files(map_dir, [f"{base}/descriptors.npy"]))
    if version < 2:
        for name in POSE_ARRAYS:
            (map_dir / base / f"{name}.npy").unlink()
            del manifest["files"][f"{base}/{name}.npy"]
    manifest["version"] = version
    (map_dir / "manifest.json").write_text(json.dumps(manifest))
    return map_dir


@pytest.fixture()
def v1_copy(map_copy: Path) -> Path:
    """A private copy of the small map in format version 1."""
    return as_version(map_copy, 1)


@pytest.fixture()
def v2_copy(map_copy: Path) -> Path:
    """A private copy of the small map in format version 2."""
    return as_version(map_copy, 2)
