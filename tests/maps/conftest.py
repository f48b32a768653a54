"""Map fixtures: the small synthetic scene, rendered once per session, and its built map."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from app.maps.extract import ExtractConfig


@pytest.fixture(scope="session")
def small_scene(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from app.maps.scene import render_scene

    out = tmp_path_factory.mktemp("scene") / "small"
    render_scene(out, "small", seed=0, workers=1)
    return out


@pytest.fixture(scope="session")
def small_map(small_scene: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A map of the small scene (paper-mat import); treat as read-only, copy to modify."""
    from app.maps.build import build_map
    from app.maps.importers import load_source

    out = tmp_path_factory.mktemp("maps") / "small"
    build_map(load_source(small_scene, "paper-mat"), out, ExtractConfig(), workers=2)
    return out


@pytest.fixture()
def map_copy(small_map: Path, tmp_path: Path) -> Path:
    """A private copy of the small map that a test may modify."""
    dst = tmp_path / "map"
    shutil.copytree(small_map, dst)
    return dst
