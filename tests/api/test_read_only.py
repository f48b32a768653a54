"""A map served read-only (VPR_MAP_READ_ONLY): localize works, admin writes are 409, and
nothing in the map's folder is created, removed or changed."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import httpx
from pydantic import SecretStr

from app.settings import Settings
from tests.api.conftest import TOKEN, serve
from tests.maps.test_store_rebuild import tree_state


def test_a_read_only_map_serves_and_refuses_writes(live: Any, tmp_path: Path) -> None:
    map_dir = tmp_path / "map"
    shutil.copytree(live.map_dir, map_dir)
    (map_dir / "gen-000099").mkdir()  # a crash's leftover: a read-only map keeps it
    before = tree_state(map_dir)
    settings = Settings(
        map=map_dir, admin_token=SecretStr(TOKEN), map_read_only=True, jobs_dir=tmp_path / "j"
    )
    photo = live.photo(live.held_out[0])
    with serve(settings) as url, httpx.Client(base_url=url, timeout=60) as client:
        ready = client.get("/ready").json()
        assert ready["status"] == "ready" and ready["read_only"] is True
        r = client.post("/localize", content=live.jpeg(7), headers={"content-type": "image/jpeg"})
        assert r.status_code == 200 and r.json()["matches"][0]["name"] == "0007.png"
        auth = {"Authorization": f"Bearer {TOKEN}"}
        writes = [
            client.post(
                "/admin/references",
                headers=auth,
                files={"image": ("new.png", photo.read_bytes(), "image/png")},
                data={"x": "1", "y": "2", "z": "1.6"},
            ),
            client.delete("/admin/references/1", headers=auth),
            client.post("/admin/index/rebuild", headers=auth),
        ]
        for w in writes:
            assert w.status_code == 409, w.text
            assert w.json()["detail"].startswith("map is read-only (VPR_MAP_READ_ONLY is set)")
        listed = client.get("/admin/references", headers=auth).json()
        assert listed["total"] == ready["images"]  # reads still work
    assert tree_state(map_dir) == before
