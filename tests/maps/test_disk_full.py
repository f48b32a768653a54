"""Map writes on a real full file system (a tmpfs the test mounts): what fails keeps
nothing, and the map opens and takes writes again once there is room."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from app.errors import StorageFull
from app.maps.store import open_map
from app.maps.writer import MapWriter
from tests.api.conftest import fill_disk, tmpfs


def _generations(map_dir: Path) -> list[str]:
    return sorted(p.name for p in map_dir.iterdir() if p.name.startswith(("gen-", ".build")))


def test_a_compaction_on_a_full_disk_leaves_no_half_generation(
    small_map: Path, tmp_path: Path
) -> None:
    with tmpfs(tmp_path / "disk", "48m") as disk:
        map_dir = disk / "map"
        shutil.copytree(small_map, map_dir)
        writer = MapWriter(map_dir)
        before = _generations(map_dir)
        fill_disk(disk / "filler")
        with pytest.raises(StorageFull, match="no space left"):
            writer.compact()
        assert _generations(map_dir) == before
        assert not list(map_dir.rglob("*.tmp*"))
        photo = np.asarray(np.random.default_rng(0).integers(0, 255, (240, 320)), np.uint8)
        with pytest.raises(StorageFull, match="the reference was not added"):
            writer.add(photo, position=[0, 0, 0], name="refused.png")
        assert not (map_dir / "images" / "refused.png").exists()
        (disk / "filler").unlink()
        n = len(open_map(map_dir).image_ids)
        assert len(writer.compact().image_ids) == n
        assert len(_generations(map_dir)) == 1 and _generations(map_dir) != before
