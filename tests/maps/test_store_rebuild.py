"""Rebuilds beside live writes, and what a crash leaves behind being cleared at start."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from app.errors import Conflict, InvalidSource
from app.maps import db
from app.maps.generation_swap import remove_orphans
from app.maps.store import open_map, read_only_reason
from app.maps.writer import MapWriter

ROOT = Path(__file__).resolve().parents[2]

# A rebuild's first half (every image's features written into a staged generation), then
# waiting to be killed: the state a crash during a rebuild leaves on disk.
STAGE_THEN_WAIT = """
import sys, time
from app.maps.generation_swap import stage_generation
from app.maps.writer import MapWriter
snap = MapWriter(sys.argv[1]).snapshot
entries = [(int(i), snap.image_features(int(i))) for i in snap.image_ids]
stage_generation(snap.path, snap, entries, snap.extract_config, "auto")
print("staged", flush=True)
time.sleep(120)
"""


@pytest.fixture(scope="module")
def tiny_map(small_scene: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A map of the small scene's first 12 photos (quick to rebuild); copy to modify."""
    from app.maps.build import build_map
    from app.maps.importers import load_source
    from app.maps.model import MapSource

    src = load_source(small_scene)
    out = tmp_path_factory.mktemp("tiny") / "map"
    build_map(MapSource(images=src.images[:12], name="tiny"), out, workers=1)
    return out


@pytest.fixture()
def tiny_copy(tiny_map: Path, tmp_path: Path) -> Path:
    shutil.copytree(tiny_map, tmp_path / "map")
    return tmp_path / "map"


def test_adds_and_removes_during_a_rebuild_are_carried_into_it(
    tiny_copy: Path, small_scene: Path
) -> None:
    map_copy = tiny_copy
    writer = MapWriter(map_copy)
    doomed = int(writer.snapshot.image_ids[5])
    doomed_file = map_copy / "images" / writer.snapshot.image(doomed).name
    photo = small_scene / "images" / "0007.png"
    done: dict[str, object] = {}

    def meanwhile(finished: int, total: int) -> None:
        if done:
            return
        with pytest.raises(Conflict, match="already running"):
            writer.rebuild()
        done["id"], _ = writer.add_reference(photo, (1.0, 2.0, 3.0), name="during.png")
        writer.remove(doomed)
        assert writer.snapshot.image(int(done["id"])).name == "during.png"  # live at once

    snap = writer.rebuild(progress=meanwhile, workers=1)
    added = int(done["id"])  # type: ignore[call-overload]
    for m in (snap, open_map(map_copy)):
        assert added in m.image_ids and doomed not in m.image_ids
        assert m.info()["added_since_base"] == 1 and m.manifest["removed_images"] == [doomed]
        # the photo is also in the map: its descriptors and the added ones tie, both found
        d, ids = m.search(m.image_features(added).descriptors[:20], 2)
        assert np.all(d < 1e-6) and np.all((m.desc_image[ids] == added).any(axis=1))
    assert not doomed_file.exists()  # unlinked once the rebuild no longer reads it
    assert not list(map_copy.glob(".building-*"))
    assert [p.name for p in map_copy.glob("gen-*")] == [snap.manifest["base"]]


def test_names_are_one_spelling_per_file(map_copy: Path, small_scene: Path) -> None:
    writer = MapWriter(map_copy)
    photo = small_scene / "images" / "0007.png"
    existing = writer.snapshot.image(int(writer.snapshot.image_ids[0])).name
    for alias in (f"./{existing}", f"{existing}/", existing.upper(), f"{existing}/x.png"):
        with pytest.raises(InvalidSource, match="would share its file"):
            writer.add(photo, (0, 0, 0), name=alias)
    image_id, snap = writer.add_reference(photo, (0, 0, 0), name="dir//./new.png")
    assert snap.image(image_id).name == "dir/new.png"
    assert (map_copy / "images" / "dir" / "new.png").is_file()
    with pytest.raises(InvalidSource, match="would share its file"):
        writer.add(photo, (0, 0, 0), name="DIR")  # a file where a folder is
    with pytest.raises(InvalidSource, match="orientation"):
        writer.add(photo, (0, 0, 0), orientation=(0, 0, 0, 0), name="q.png")


def test_leftovers_of_a_crash_are_removed_at_start(map_copy: Path) -> None:
    base = open_map(map_copy).manifest["base"]
    (map_copy / "gen-000099").mkdir()
    (map_copy / "gen-000099" / "descriptors.npy").write_bytes(bytes(1000))
    (map_copy / ".building-0123456789ab").mkdir()
    (map_copy / "images" / ".0001.png.tmp4242").write_bytes(b"half")
    removed = remove_orphans(map_copy)
    assert sorted(removed) == [".0001.png.tmp4242", ".building-0123456789ab", "gen-000099"]
    assert [p.name for p in map_copy.glob("gen-*")] == [base]
    assert remove_orphans(map_copy) == [] and open_map(map_copy).manifest["base"] == base


def test_sigkill_during_a_rebuild_leaves_a_consistent_map_and_no_orphan(tiny_copy: Path) -> None:
    map_copy = tiny_copy
    before = open_map(map_copy)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-c", STAGE_THEN_WAIT, str(map_copy)],
        env=env,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None and proc.stdout.readline().strip() == "staged"
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert list(map_copy.glob(".building-*"))
    after = open_map(map_copy)
    assert after.generation == before.generation
    np.testing.assert_array_equal(after.image_ids, before.image_ids)
    assert any(n.startswith(".building-") for n in remove_orphans(map_copy))
    assert not list(map_copy.glob(".building-*"))


def tree_state(folder: Path) -> dict[str, tuple[int, int]]:
    """{relative path: (size, mtime in ns)} of everything below ``folder``, folders included."""
    return {
        str(p.relative_to(folder)): (p.stat().st_size if p.is_file() else -1, p.stat().st_mtime_ns)
        for p in [folder, *folder.rglob("*")]
    }


def test_a_map_opened_read_only_changes_nothing_in_its_folder(map_copy: Path) -> None:
    """A read-only volume's map (forced here: root may write anywhere): no leftover removed,
    no -wal/-shm or lock file made, no file touched, and it answers searches."""
    (map_copy / "gen-000099").mkdir()
    (map_copy / "images" / ".0001.png.tmp4242").write_bytes(b"half")
    before = tree_state(map_copy)
    assert read_only_reason(map_copy) is None  # writable: only the setting makes it read-only
    assert read_only_reason(map_copy, forced=True) == "VPR_MAP_READ_ONLY is set"
    snap = open_map(map_copy, read_only=True)
    q = snap.image_features(int(snap.image_ids[3])).descriptors
    dist, ids = snap.search(q, 2)
    assert np.mean(snap.desc_image[ids[:, 0]] == snap.image_ids[3]) > 0.9  # its own photo
    assert tree_state(map_copy) == before
    assert not list(map_copy.glob("map.sqlite-*")) and not list(map_copy.glob(".*.lock"))


def test_a_read_only_open_reads_changes_still_in_the_write_ahead_log(map_copy: Path) -> None:
    """A -wal file with committed rows (a crash before SQLite folded them in) is read, not
    ignored as an immutable open would."""
    writer = db.connect(map_copy)
    writer.execute("PRAGMA wal_autocheckpoint=0")
    writer.execute("UPDATE images SET label = 'moved' WHERE id = 1")  # committed, in the WAL
    try:
        assert (map_copy / "map.sqlite-wal").stat().st_size > 0
        conn = db.connect(map_copy, read_only=True)
        label = conn.execute("SELECT label FROM images WHERE id = 1").fetchone()[0]
        conn.close()
        assert label == "moved"
    finally:
        writer.close()
