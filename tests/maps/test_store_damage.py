"""A damaged or mismatched map is refused with a message naming what is wrong."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import pytest

from app.errors import MapError
from app.maps.store import open_map


def _base(map_dir: Path) -> Path:
    return map_dir / json.loads((map_dir / "manifest.json").read_text())["base"]


def test_truncated_faiss_file_is_refused(map_copy: Path) -> None:
    index = _base(map_copy) / "faiss.index"
    data = index.read_bytes()
    index.write_bytes(data[: len(data) // 2])
    with pytest.raises(MapError, match=r"faiss\.index: size \d+ bytes, manifest expects \d+"):
        open_map(map_copy)


def test_altered_index_file_is_refused(map_copy: Path) -> None:
    """The descriptors live in faiss.index: one byte changed there is caught by its CRC."""
    path = _base(map_copy) / "faiss.index"
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(MapError, match=r"faiss\.index: crc32 .* \(file altered\)"):
        open_map(map_copy)


def test_altered_descriptor_file_of_a_version_1_map_is_refused(v1_copy: Path) -> None:
    map_copy = v1_copy
    path = _base(map_copy) / "descriptors.npy"
    data = bytearray(path.read_bytes())
    data[-7] ^= 0xFF  # same size, one byte changed
    path.write_bytes(bytes(data))
    with pytest.raises(MapError, match=r"descriptors\.npy: crc32 .* \(file altered\)"):
        open_map(map_copy)


def test_edited_sqlite_row_is_refused(map_copy: Path) -> None:
    conn = sqlite3.connect(map_copy / "map.sqlite")
    conn.execute("UPDATE images SET x = x + 1.5 WHERE id = 7")
    conn.commit()
    conn.close()
    with pytest.raises(MapError, match=r"images row id=7 .* modified outside the map tools"):
        open_map(map_copy)


def test_edited_observation_is_refused(map_copy: Path) -> None:
    conn = sqlite3.connect(map_copy / "map.sqlite")
    conn.execute("UPDATE observations SET x = x + 3 WHERE rowid = 5")
    conn.commit()
    conn.close()
    with pytest.raises(MapError, match="points/observations tables differ"):
        open_map(map_copy)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"version": 99}, "format version 99, this build reads 1, 2, 3"),
        ({"format": "other"}, "format 'other', expected 'vpr-map'"),
    ],
)
def test_mismatched_manifest_is_refused(map_copy: Path, change: dict, message: str) -> None:
    path = map_copy / "manifest.json"
    path.write_text(json.dumps({**json.loads(path.read_text()), **change}))
    with pytest.raises(MapError, match=message):
        open_map(map_copy)


def test_missing_manifest_or_file(map_copy: Path, tmp_path: Path) -> None:
    with pytest.raises(MapError, match="not a map"):
        open_map(tmp_path / "nothing")
    (_base(map_copy) / "kp_xy.npy").unlink()
    with pytest.raises(MapError, match=r"kp_xy\.npy: file missing"):
        open_map(map_copy)
