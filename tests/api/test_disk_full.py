"""Admin writes on a map whose disk fills up: a real tmpfs of a few MB, mounted by the test,
and real servers on loopback. An add answers 201 iff it is durable (it survives SIGKILL and a
restart), 507 with nothing kept otherwise; never a 500."""

from __future__ import annotations

import json
import logging
import os
import shutil
from pathlib import Path

import httpx
import pytest
from pydantic import SecretStr

from app.settings import Settings
from tests.api.conftest import TOKEN, Live, fill_disk, serve, serve_process, tmpfs

HEADERS = {"Authorization": f"Bearer {TOKEN}"}


def _add(url: str, data: bytes, name: str) -> httpx.Response:
    return httpx.post(
        f"{url}/admin/references",
        headers=HEADERS,
        files={"image": (name, data, "image/jpeg")},
        data={"x": "1", "y": "2", "z": "1.6", "name": name},
        timeout=120,
    )


def _names(url: str) -> set[str]:
    r = httpx.get(f"{url}/admin/references", headers=HEADERS, params={"limit": 1000})
    assert r.status_code == 200, r.text
    return {i["name"] for i in r.json()["items"]}


def _leftovers(map_dir: Path, base: str) -> list[str]:
    """Temp files and generation folders a failed write could have left behind."""
    return sorted(
        str(p.relative_to(map_dir))
        for p in map_dir.rglob("*")
        if ".tmp" in p.name or (p.name.startswith(("gen-", ".building-")) and p.name != base)
    )


def test_adds_on_a_full_disk_are_201_iff_durable_under_sigkill(live: Live, tmp_path: Path) -> None:
    photos = [live.jpeg(s) for s in (*live.held_out, 5, 7, 9, 11, 13)]
    with tmpfs(tmp_path / "disk", "24m") as disk:
        map_dir = disk / "map"
        shutil.copytree(live.map_dir, map_dir)
        base = json.loads((map_dir / "manifest.json").read_text())["base"]
        answers: dict[str, httpx.Response] = {}
        with serve_process(map_dir, {"VPR_ADMIN_TOKEN": TOKEN}) as (url, proc):
            assert _add(url, photos[0], "before.jpg").status_code == 201
            fill_disk(disk / "filler")
            size = (disk / "filler").stat().st_size
            for n, data in enumerate(photos[1:]):
                # free a little more room each time: refused adds first, then durable ones
                os.truncate(disk / "filler", size - n * 48 * 1024)
                answers[f"full-{n}.jpg"] = r = _add(url, data, f"full-{n}.jpg")
                assert r.status_code in (201, 507), r.text
                if r.status_code == 507:
                    assert "no space left" in r.json()["detail"]
                    assert "the reference was not added" in r.json()["detail"]
                else:
                    assert r.json()["durable"] is True
            listed = _names(url)
            proc.kill()  # SIGKILL: nothing is flushed or closed
            proc.wait()
        kept = {n for n, r in answers.items() if r.status_code == 201}
        refused = set(answers) - kept
        assert refused and kept, {n: r.status_code for n, r in answers.items()}
        assert kept | {"before.jpg"} <= listed and not refused & listed
        (disk / "filler").unlink()
        assert _leftovers(map_dir, base) == []
        with serve_process(map_dir, {"VPR_ADMIN_TOKEN": TOKEN}) as (url, _):
            after = _names(url)
            assert kept | {"before.jpg"} <= after and not refused & after  # what was said
            for name in sorted(refused):  # nothing of them was kept: the same name is free
                assert _add(url, photos[1], name).status_code == 201


def test_a_delete_on_a_full_disk_is_200_or_507_and_holds(live: Live, tmp_path: Path) -> None:
    with tmpfs(tmp_path / "disk", "24m") as disk:
        map_dir = disk / "map"
        shutil.copytree(live.map_dir, map_dir)
        with serve_process(map_dir, {"VPR_ADMIN_TOKEN": TOKEN}) as (url, proc):
            items = httpx.get(f"{url}/admin/references", headers=HEADERS).json()["items"]
            victim = items[0]
            fill_disk(disk / "filler")
            r = httpx.delete(f"{url}/admin/references/{victim['id']}", headers=HEADERS)
            assert r.status_code in (200, 507), r.text
            deleted = r.status_code == 200
            assert (victim["name"] in _names(url)) is not deleted
            proc.kill()
            proc.wait()
        (disk / "filler").unlink()
        with serve_process(map_dir, {"VPR_ADMIN_TOKEN": TOKEN}) as (url, _):
            assert (victim["name"] in _names(url)) is not deleted
            r = httpx.delete(f"{url}/admin/references/{victim['id']}", headers=HEADERS)
            assert r.status_code == (404 if deleted else 200)


def test_an_add_whose_compaction_has_no_room_is_201_and_says_so(
    live: Live, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The compaction after an add (due at every add here) once failed on the full disk and
    answered 500 for an add that was stored; it is put off now, and the answer says so."""
    import app.maps.compaction as compaction

    monkeypatch.setattr(compaction, "COMPACT_MIN", 0)
    monkeypatch.setattr(compaction, "COMPACT_FRACTION", 0.0)
    with tmpfs(tmp_path / "disk", "40m") as disk:
        map_dir = disk / "map"
        shutil.copytree(live.map_dir, map_dir)
        settings = Settings(map=map_dir, admin_token=SecretStr(TOKEN), jobs_dir=tmp_path / "j")
        with serve(settings) as url:
            fill_disk(disk / "filler")
            os.truncate(disk / "filler", (disk / "filler").stat().st_size - 2 * 2**20)
            r = _add(url, live.jpeg(live.held_out[0]), "compact-me.jpg")
            assert r.status_code == 201, r.text
            assert "compaction put off" in r.json()["warning"]
            (disk / "filler").unlink()
            r = _add(url, live.jpeg(live.held_out[1]), "then-compacted.jpg")
            assert r.status_code == 201 and r.json()["warning"] is None, r.text
            assert {"compact-me.jpg", "then-compacted.jpg"} <= _names(url)


# -- case 13: a single worker does not reload its own writes ---------------------------------
def test_a_single_worker_does_not_reload_its_own_writes(
    private: Live, caplog: pytest.LogCaptureFixture
) -> None:
    photos = [private.jpeg(s) for s in (5, 7, 9, 11)]
    with caplog.at_level(logging.INFO, logger="app.api"):
        for n in range(12):
            r = _add(private.url, photos[n % 4], f"own-{n}.jpg")
            assert r.status_code == 201, r.text
    reloads = [r.getMessage() for r in caplog.records if "another process" in r.getMessage()]
    assert reloads == []
    assert httpx.get(f"{private.url}/ready").json()["status"] == "ready"
