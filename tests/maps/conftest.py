"""Fixtures of the map tests: a map in the older format version 1."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from app.maps import index as fx
from app.maps.generation import describe_files


def as_version_1(map_dir: Path) -> Path:
    """Turn a map into the version-1 layout: descriptors.npy beside faiss.index (the same
    vectors again), listed in the manifest's file table."""
    manifest = json.loads((map_dir / "manifest.json").read_text())
    base = manifest["base"]
    index = fx.read_index(map_dir / base / "faiss.index")
    vectors = fx.stored_vectors(index)
    assert vectors is not None
    np.save(map_dir / base / "descriptors.npy", np.ascontiguousarray(vectors))
    manifest["files"].update(describe_files(map_dir, [f"{base}/descriptors.npy"]))
    manifest["version"] = 1
    (map_dir / "manifest.json").write_text(json.dumps(manifest))
    return map_dir


@pytest.fixture()
def v1_copy(map_copy: Path) -> Path:
    """A private copy of the small map in format version 1."""
    return as_version_1(map_copy)
