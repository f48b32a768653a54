"""A map is checked before it is served: file table, shapes, counts, dims, the database.

Every error names the file it is about.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from app.errors import MapError
from app.maps.generation import describe_files
from app.maps.store import open_map


def _manifest(map_dir: Path) -> dict:
    return json.loads((map_dir / "manifest.json").read_text())


def _write_manifest(map_dir: Path, manifest: dict) -> None:
    (map_dir / "manifest.json").write_text(json.dumps(manifest))


def test_wrong_dimension_is_refused(map_copy: Path) -> None:
    _write_manifest(map_copy, {**_manifest(map_copy), "dim": 128})
    with pytest.raises(MapError, match=r"manifest\.json: dim 128, .* give 64-D descriptors"):
        open_map(map_copy)


def test_manifest_without_checksums_is_refused(map_copy: Path) -> None:
    m = _manifest(map_copy)
    kp = map_copy / m["base"] / "kp_xy.npy"
    data = bytearray(kp.read_bytes())
    data[-100:] = bytes(100)  # garbled, same size
    kp.write_bytes(bytes(data))
    _write_manifest(map_copy, {**m, "files": {}})
    with pytest.raises(MapError, match=r"manifest\.json: no checksum for .*image_ids\.npy"):
        open_map(map_copy)
    with pytest.raises(MapError, match="no checksum"):
        open_map(map_copy, verify=False)  # not even the shapes are trusted without the table


@pytest.mark.parametrize(
    ("base", "words"), [("../elsewhere", "not a generation folder"), ("gen-1", "not a gen")]
)
def test_base_outside_the_map_is_refused(map_copy: Path, base: str, words: str) -> None:
    _write_manifest(map_copy, {**_manifest(map_copy), "base": base})
    with pytest.raises(MapError, match=words):
        open_map(map_copy)


@pytest.mark.parametrize(
    ("array", "bad"),
    [
        ("descriptors", lambda a: a[:, :32]),  # 32-D rows under a 64-D manifest
        ("kp_xy", lambda a: a[:-1]),  # one keypoint short
        ("histograms", lambda a: a.astype(np.float64)),  # wrong dtype
        ("offsets", lambda a: a[::-1].copy()),  # not rising
        ("obs_point", lambda a: a + 10**9),  # points that do not exist
    ],
)
def test_arrays_that_disagree_are_refused_even_with_fresh_checksums(
    v1_copy: Path, array: str, bad: object
) -> None:
    """As if edited by a tool that also rewrote the file table: shapes still catch it (on a
    version-1 map, which has descriptors.npy beside the index)."""
    map_copy = v1_copy
    m = _manifest(map_copy)
    path = map_copy / m["base"] / f"{array}.npy"
    np.save(path, bad(np.load(path)))  # type: ignore[operator]
    m["files"].update(describe_files(map_copy, [f"{m['base']}/{array}.npy"]))
    _write_manifest(map_copy, m)
    with pytest.raises(MapError, match=re.escape(array) + r"|observations"):
        open_map(map_copy)


@pytest.mark.parametrize(
    "damage",
    [
        lambda data: b"this is not a database" + data[22:],
        lambda data: data[: len(data) // 3],
        lambda data: data[:8192] + bytes(4096) + data[12288:],  # a zeroed page in the middle
    ],
    ids=["garbage header", "truncated", "zeroed page"],
)
def test_damaged_database_is_refused_naming_it(map_copy: Path, damage: object) -> None:
    path = map_copy / "map.sqlite"
    for extra in ("map.sqlite-wal", "map.sqlite-shm"):
        (map_copy / extra).unlink(missing_ok=True)
    path.write_bytes(damage(path.read_bytes()))  # type: ignore[operator]
    with pytest.raises(MapError) as err:
        open_map(map_copy)
    assert str(path) in str(err.value)
