"""Shared fixtures: the vendored reference data, the small synthetic scene and its maps."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

SURF_REFERENCE = Path(__file__).resolve().parent / "data" / "surf-reference"


@pytest.fixture(scope="session")
def surf_reference() -> Path:
    """OpenCV's own SURF outputs on a few images (tests/data/surf-reference/README.md)."""
    assert SURF_REFERENCE.is_dir(), f"vendored reference data missing at {SURF_REFERENCE}"
    return SURF_REFERENCE


@pytest.fixture(scope="session")
def small_scene_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The small synthetic scene (seed 0), rendered once per session."""
    from app.scene import render_scene

    out = tmp_path_factory.mktemp("small-scene")
    render_scene(out, "small", seed=0)
    return out


@pytest.fixture(scope="session")
def small_scene_flat_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The small scene (seed 0) rendered with the photometric jitter off: the same views,
    noise and blur as ``small_scene_dir``, only the tone of each photo differs."""
    from app.scene import render_scene

    out = tmp_path_factory.mktemp("small-scene-flat")
    render_scene(out, "small", seed=0, photometric={"exposure": 0, "gamma": 0, "white_balance": 0})
    return out


@pytest.fixture(scope="session")
def small_map_dir(small_scene_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A calibrated map of every photo of the small scene, built once per session (read-only)."""
    from app.localize.prepare import prepare_map
    from app.maps.importers import load_source

    out = tmp_path_factory.mktemp("small-map") / "map"
    prepare_map(load_source(small_scene_dir), out)
    return out


@pytest.fixture(scope="session")
def small_scene(small_scene_dir: Path) -> Path:
    """The small synthetic scene (the same render as ``small_scene_dir``)."""
    return small_scene_dir


@pytest.fixture(scope="session")
def small_map(small_scene: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A map of the small scene (paper-mat import, storage only: no calibration); treat as
    read-only, copy to modify."""
    from app.maps.build import build_map
    from app.maps.extract import ExtractConfig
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
