"""Shared fixtures: paths to the reference data beside the project."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
SURF_REFERENCE = SHARED / "surf-reference"


@pytest.fixture(scope="session")
def surf_reference() -> Path:
    if not SURF_REFERENCE.is_dir():
        pytest.skip(f"reference data not found at {SURF_REFERENCE}")
    return SURF_REFERENCE


@pytest.fixture(scope="session")
def small_scene_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The small synthetic scene (seed 0), rendered once per session."""
    from app.maps.scene import render_scene

    out = tmp_path_factory.mktemp("small-scene")
    render_scene(out, "small", seed=0)
    return out


@pytest.fixture(scope="session")
def small_map_dir(small_scene_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A map of every photo of the small scene, built once per session (treat as read-only)."""
    from app.maps.build import build_map
    from app.maps.importers import load_source

    out = tmp_path_factory.mktemp("small-map") / "map"
    build_map(load_source(small_scene_dir), out)
    return out
