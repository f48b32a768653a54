"""The comparison run once per session on the small scene's calibrated map."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import pytest

from app.evaluation import run_comparison
from app.maps.store import open_map

BACKENDS = ["surf", "icp_bp", "emd"]
OUTSIDE = ("graf1_640x480.png", "box.png")  # photos of places the small scene does not show


@pytest.fixture(scope="session")
def eval_map(small_map_dir: Path) -> Any:
    """The small scene's calibrated map (read-only)."""
    return open_map(small_map_dir)


@pytest.fixture(scope="session")
def outside_dir(surf_reference: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("outside")
    for name in OUTSIDE:
        shutil.copy(surf_reference / "images" / name, out / name)
    (out / "notes.txt").write_text("not an image: skipped")
    return out


@pytest.fixture(scope="session")
def compared(
    eval_map: Any, outside_dir: Path, tmp_path_factory: pytest.TempPathFactory
) -> tuple[Path, dict, list]:
    """(output folder, report, progress fractions seen) of the three-way comparison."""
    out = tmp_path_factory.mktemp("compare")
    seen: list[float] = []
    report = run_comparison(eval_map, BACKENDS, out, progress=seen.append, outside=outside_dir)
    return out, report, seen
