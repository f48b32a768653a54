"""Session stores: expiry, least-recently-seen eviction, atomic steps across processes."""

from __future__ import annotations

import multiprocessing as mp
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.api.session_sqlite import SqliteStore
from app.api.session_store import MemoryStore, SessionRecord, touched
from app.localize.tracking.filter import TrackConfig, initial_state


def bump(now: float):  # type: ignore[no-untyped-def]
    """A change that counts one frame (what a localize with a session does)."""

    def change(rec: SessionRecord | None) -> SessionRecord:
        state = initial_state(5, TrackConfig())
        if rec is None:
            return SessionRecord("x", now, now, "m", 1, 1, 1, state, {"n": 1})
        return touched(
            rec,
            now,
            frames=rec.frames + 1,
            total_frames=rec.total_frames + 1,
            last={"n": rec.last.get("n", 0) + 1},
        )

    return change


def stores(tmp_path: Path, ttl: float, most: int) -> list:  # type: ignore[type-arg]
    return [MemoryStore(ttl, most), SqliteStore(tmp_path / "s", ttl, most)]


@pytest.mark.parametrize("kind", [0, 1], ids=["memory", "sqlite"])
def test_expiry_and_eviction(tmp_path: Path, kind: int) -> None:
    store = stores(tmp_path, ttl=10.0, most=2)[kind]
    store.step("a", 0.0, lambda r: SessionRecord("a", 0, 0, "m", 1, 1, 1, None))
    store.step("b", 1.0, lambda r: SessionRecord("b", 1, 1, "m", 1, 1, 1, None))
    store.step("a", 2.0, bump(2.0))  # a seen again: b is now the least recently seen
    store.step("c", 3.0, lambda r: SessionRecord("c", 3, 3, "m", 1, 1, 1, None))
    assert store.get("b", 3.0) is None and store.count(3.0) == 2
    rec = store.get("a", 3.0)
    assert rec is not None and rec.frames == 2
    assert store.get("a", 12.5) is None  # idle 10.5 s > ttl
    assert store.get("c", 12.5) is not None
    assert store.delete("c") and not store.delete("c")
    assert store.count(12.5) == 0


def test_sqlite_keeps_the_state_and_survives_damage(tmp_path: Path) -> None:
    store = SqliteStore(tmp_path, 60.0, 8)
    store.step("x", 0.0, bump(0.0))
    again = SqliteStore(tmp_path, 60.0, 8)  # another process opening the same file
    rec = again.get("x", 1.0)
    assert rec is not None and rec.state is not None
    np.testing.assert_allclose(rec.state.belief, initial_state(5, TrackConfig()).belief)
    import sqlite3

    with sqlite3.connect(tmp_path / SqliteStore.FILE) as db:
        db.execute("UPDATE sessions SET state = x'00ff'")
    rec = again.get("x", 1.0)
    assert rec is not None and rec.state is None  # unreadable state: the track starts over


def _hammer(directory: str, n: int, go: Any) -> None:
    store = SqliteStore(Path(directory), 600.0, 8)
    go.wait(60)
    for i in range(n):
        change = bump(float(i))

        def slow(rec: SessionRecord | None, change=change) -> SessionRecord:  # type: ignore[no-untyped-def]
            time.sleep(0.002)  # a step that takes a while: the other process must wait
            return change(rec)

        store.step("x", float(i), slow)


def test_sqlite_steps_do_not_interleave_across_processes(tmp_path: Path) -> None:
    ctx = mp.get_context("spawn")
    go = ctx.Event()
    procs = [ctx.Process(target=_hammer, args=(str(tmp_path), 40, go)) for _ in range(2)]
    for p in procs:
        p.start()
    time.sleep(1.5)  # both have opened the store
    go.set()
    for p in procs:
        p.join(120)
        assert p.exitcode == 0
    rec = SqliteStore(tmp_path, 600.0, 8).get("x", 40.0)
    assert rec is not None
    assert rec.frames == 80 and rec.last["n"] == 80  # no step lost to a concurrent one


def test_sqlite_store_whose_folder_is_removed_comes_back(tmp_path: Path) -> None:
    import shutil

    from app.errors import StorageUnavailable

    store = SqliteStore(tmp_path / "s", 60.0, 8)
    store.step("x", 0.0, bump(0.0))
    shutil.rmtree(tmp_path / "s")
    with pytest.raises(StorageUnavailable, match="SQLITE_CANTOPEN"):
        store.step("x", 1.0, bump(1.0))
    assert store.step("x", 2.0, bump(2.0)).frames == 1  # a new, empty store
    assert (tmp_path / "s" / "sessions.sqlite").is_file()
