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
    first = int(writer.snapshot.image_ids[0])
    for alias in (f"./{existing}", f"{existing}/", existing.upper()):
        with pytest.raises(InvalidSource, match=rf"'{existing}' already exists .* \(id {first}\)"):
            writer.add(photo, (0, 0, 0), name=alias)
    with pytest.raises(InvalidSource, match="would share its file"):
        writer.add(photo, (0, 0, 0), name=f"{existing}/x.png")  # a folder where a file is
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
    proc.stdout.close()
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


# What a server does with a map it finds it cannot write, in a process that really cannot.
OPEN_UNWRITABLE = """
import sys
from app.errors import MapReadOnly
from app.maps.generation_swap import remove_orphans
from app.maps.store import open_map, read_only_reason
from app.maps.writer import MapWriter
path = sys.argv[1]
print(read_only_reason(path))
print(remove_orphans(path))
snap = open_map(path)
q = snap.image_features(int(snap.image_ids[3])).descriptors
ids = snap.search(q, 2)[1]
print(float((snap.desc_image[ids[:, 0]] == snap.image_ids[3]).mean()))
try:
    MapWriter(path)
except MapReadOnly as exc:
    print(exc)
"""


def unwritable(folder: Path) -> list[str]:
    """A command prefix under which ``folder`` (already chmod'ed read-only) cannot be
    written: nothing for a user other than root; for root, who writes anyway, a read-only
    bind mount in a private mount namespace (a ``:ro`` volume's EROFS), or where mounting
    is not allowed, the capabilities that override file modes dropped."""
    if os.geteuid() != 0:
        return []
    if subprocess.run(["unshare", "--mount", "true"], capture_output=True).returncode == 0:
        script = 'mount --bind "$0" "$0" && mount -o remount,bind,ro "$0" && exec "$@"'
        return ["unshare", "--mount", "--propagation", "private", "sh", "-c", script, str(folder)]
    return ["setpriv", "--inh-caps=-all", "--bounding-set=-dac_override,-dac_read_search,-fowner"]


def test_a_folder_this_process_cannot_write_is_served_as_it_is(map_copy: Path) -> None:
    """In a process that cannot write the map's folder: it says so, keeps the leftovers,
    opens SQLite without a -wal/-shm or lock file, searches, and refuses a writer; nothing
    in the folder changes."""
    (map_copy / "gen-000099").mkdir()
    (map_copy / "images" / ".0001.png.tmp4242").write_bytes(b"half")
    tree = [map_copy, *map_copy.rglob("*")]
    for p in tree:
        p.chmod(0o555 if p.is_dir() else 0o444)
    try:
        before = tree_state(map_copy)
        env = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONDONTWRITEBYTECODE": "1"}
        out = subprocess.run(
            [*unwritable(map_copy), sys.executable, "-c", OPEN_UNWRITABLE, str(map_copy)],
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert out.returncode == 0, out.stderr
        reason, removed, own, refused = out.stdout.splitlines()
        assert reason == f"{map_copy} cannot be written" and removed == "[]"
        assert float(own) > 0.9  # its own photo
        assert refused.startswith(f"map is read-only ({map_copy} cannot be written)")
        assert tree_state(map_copy) == before
        assert not list(map_copy.glob("map.sqlite-*")) and not list(map_copy.glob(".*.lock"))
    finally:
        for p in tree:
            p.chmod(0o755 if p.is_dir() else 0o644)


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
