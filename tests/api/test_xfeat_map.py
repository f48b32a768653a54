"""A map built with the ``xfeat`` preset, served by a real server on loopback: queries are
described with the map's own network, a night-like photo is localized at its spot, and a photo
added through the admin API is described with XFeat too."""

from __future__ import annotations

from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest
from pydantic import SecretStr

from app.settings import Settings
from tests.api.conftest import TOKEN, serve

STEP = 48  # pixels the camera pans between two photos of the street


def _pan(scene: np.ndarray, k: int) -> np.ndarray:
    """Photo k of a camera panning along a wall: a 640x360 window moved k steps right."""
    return np.ascontiguousarray(scene[60:420, k * STEP : k * STEP + 640])


@pytest.fixture(scope="module")
def scene(surf_reference: Path) -> np.ndarray:
    wall = cv2.imread(str(surf_reference / "images" / "graf1.png"), cv2.IMREAD_GRAYSCALE)
    return cv2.resize(wall, (1000, 800), interpolation=cv2.INTER_LINEAR)


@pytest.fixture(scope="module")
def xfeat_map(scene: np.ndarray, tmp_path_factory: pytest.TempPathFactory) -> Path:
    from app.describe.config import preset_config
    from app.localize.prepare import prepare_map
    from app.maps.importers import load_source

    src = tmp_path_factory.mktemp("pan")
    lines = ["name,label,x,y,z"]
    for k in range(0, 8):
        if k == 5:
            continue  # left out, added through the admin API below
        cv2.imwrite(str(src / f"{k:02d}.png"), _pan(scene, k))
        lines.append(f"{k:02d}.png,pan,{k},0,0")
    (src / "poses.csv").write_text("\n".join(lines) + "\n")
    out = tmp_path_factory.mktemp("pan-map") / "map"
    prepare_map(load_source(src, "csv"), out, config=preset_config("xfeat"))
    return out


def _night(photo: np.ndarray) -> bytes:
    """The photo taken again at dusk: a third of the light, a gamma, sensor noise."""
    rng = np.random.default_rng(7)
    dark = (photo.astype(np.float32) / 255) ** 1.4 * 85 + rng.normal(0, 3, photo.shape)
    ok, buf = cv2.imencode(".jpg", np.clip(dark, 0, 255).astype(np.uint8))
    assert ok
    return buf.tobytes()


def test_an_xfeat_map_localizes_and_grows_over_http(
    xfeat_map: Path, scene: np.ndarray, tmp_path: Path
) -> None:
    settings = Settings(map=xfeat_map, admin_token=SecretStr(TOKEN), jobs_dir=tmp_path / "jobs")
    with serve(settings) as url, httpx.Client(base_url=url, timeout=60) as client:
        ready = client.get("/ready").json()
        assert ready["status"] == "ready" and ready["features"] == "xfeat"
        assert ready["descriptors"] <= 7 * 1000

        r = client.post("/localize", content=_night(_pan(scene, 3)),
                        headers={"content-type": "image/jpeg"})  # fmt: skip
        assert r.status_code == 200, r.text
        body = r.json()
        assert body["localized"] is True, body["reason"]
        assert body["matches"][0]["name"] == "03.png"
        assert body["matches"][0]["inliers"] >= 24  # 1.5 x what chance gives XFeat
        assert body["timing_ms"]["features"] > 0

        ok, png = cv2.imencode(".png", _pan(scene, 5))
        assert ok
        added = client.post(
            "/admin/references",
            headers={"Authorization": f"Bearer {TOKEN}"},
            files={"image": ("05.png", png.tobytes(), "image/png")},
            data={"x": "5", "y": "0", "z": "0"},
        )
        assert added.status_code == 201, added.text
        assert 300 <= added.json()["n_keypoints"] <= 1000
        r = client.post("/localize", content=_night(_pan(scene, 5)),
                        headers={"content-type": "image/jpeg"})  # fmt: skip
        best = r.json()["matches"][0]
        assert r.json()["localized"] is True and best["image_id"] == added.json()["id"]
