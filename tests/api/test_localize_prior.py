"""POST /localize with a prior (``near``, ``radius``; ``lat``, ``lon``) and the answer's ``geo``
on a geo-referenced map: photos with EXIF GPS -> ENU -> the answer's WGS84 within 1 mm."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from app.geo import GeoOrigin
from app.maps.importers.exif_gps import read_fix
from app.settings import Settings
from tests.api.conftest import serve
from tests.maps.test_importers_exif import tag

ORIGIN = GeoOrigin(-27.4775, 153.0280, 25.0)  # the scene's ENU frame placed in Brisbane


def _post(client: httpx.Client, data: bytes, **params: object) -> httpx.Response:
    return client.post("/localize", content=data, headers={"content-type": "image/jpeg"},
                       params=params)  # fmt: skip


def _positions(body: dict) -> np.ndarray:
    return np.array([[m["position"][a] for a in "xyz"] for m in body["matches"]])


def test_near_keeps_to_the_radius(live: Any, client: httpx.Client) -> None:
    import csv

    with open(live.scene_dir / "poses.csv", newline="") as f:
        truth = {
            int(r["name"][:4]): np.array([float(r[c]) for c in "xyz"]) for r in csv.DictReader(f)
        }
    photo = live.jpeg(25)  # held out of the map
    here = truth[25]
    r = _post(client, photo, near=",".join(map(str, here)), radius=4, k=20)
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["localized"] and body["geo"] is None  # no geodetic origin on this map
    assert (np.linalg.norm(_positions(body) - here, axis=1) <= 4).all()
    elsewhere = truth[50]
    r = _post(client, photo, near=",".join(map(str, elsewhere)), radius=3, k=20)
    body = r.json()
    assert r.status_code == 200 and body["matches"]
    assert (np.linalg.norm(_positions(body) - elsewhere, axis=1) <= 3).all()  # never outside
    r = _post(client, photo, near="1e5,0,0", radius=1)
    assert r.status_code == 200 and not r.json()["localized"]
    assert "no reference of the map lies within 1" in r.json()["reason"]


@pytest.mark.parametrize(
    ("params", "message"),
    [
        ({"near": "1,2", "radius": 1}, "three finite numbers"),
        ({"near": "a,b,c", "radius": 1}, "three finite numbers"),
        ({"near": "1,2,nan", "radius": 1}, "three finite numbers"),
        ({"near": "1,2,3"}, "needs radius"),
        ({"radius": 5}, "radius needs near"),
        ({"near": "1,2,3", "radius": -1}, "radius"),
        ({"near": "1,2,3", "radius": "nan"}, "radius"),
        ({"lat": 1.0, "lon": 2.0, "radius": 5}, "no geodetic origin"),
        ({"lat": 1.0, "radius": 5}, "go together"),
        ({"lat": 91, "lon": 0, "radius": 5}, "lat"),
        ({"near": "1,2,3", "radius": 1, "backend": "emd"}, "needs backend surf"),
    ],
)
def test_bad_priors_are_422(live: Any, client: httpx.Client, params: dict, message: str) -> None:
    r = _post(client, live.jpeg(25), **params)
    assert r.status_code == 422, r.text
    assert message in r.text


@pytest.fixture(scope="module")
def geo_live(
    small_scene_dir: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[tuple[str, list[Path]]]:
    """A server on a map of 10 photos tagged with EXIF GPS (the scene's positions placed
    about ORIGIN), imported with --format exif-gps."""
    import csv

    from app.localize.prepare import prepare_map
    from app.maps.importers import load_source

    with open(small_scene_dir / "poses.csv", newline="") as f:
        rows = list(csv.DictReader(f))[:10]
    src = tmp_path_factory.mktemp("exif") / "src"
    photos = []
    for r in rows:
        lat, lon, h = ORIGIN.to_geodetic(np.array([float(r[c]) for c in "xyz"]))
        photos.append(
            tag(small_scene_dir / "images" / r["name"], src / f"{r['name'][:4]}.jpg", lat, lon, h)
        )
    out = tmp_path_factory.mktemp("exif-map") / "map"
    prepare_map(load_source(src, "exif-gps"), out)
    with serve(Settings(map=out)) as url:
        yield url, photos


def test_geo_round_trip_within_a_millimetre(geo_live: tuple[str, list[Path]]) -> None:
    url, photos = geo_live
    with httpx.Client(base_url=url, timeout=60) as client:
        for photo in photos[3:6]:
            r = _post(client, photo.read_bytes(), k=1)
            assert r.status_code == 200, r.text
            body = r.json()
            assert body["localized"] and body["matches"][0]["name"] == photo.name
            geo = body["geo"]
            assert geo["of"] == "estimate" and geo["orientation"] is None
            lat, lon, h = read_fix(photo)  # the original, as its EXIF holds it
            north = (geo["lat"] - lat) * math.pi / 180 * 6.37e6
            east = (geo["lon"] - lon) * math.pi / 180 * 6.37e6 * math.cos(math.radians(lat))
            assert math.hypot(north, east) < 1e-3 and abs(geo["h"] - h) < 1e-3


def test_lat_lon_prior_on_a_geo_map(geo_live: tuple[str, list[Path]]) -> None:
    url, photos = geo_live
    lat, lon, _ = read_fix(photos[4])
    with httpx.Client(base_url=url, timeout=60) as client:
        r = _post(client, photos[4].read_bytes(), lat=lat, lon=lon, radius=2.5, k=10)
        assert r.status_code == 200, r.text
        body = r.json()
        assert body["localized"] and body["matches"][0]["name"] == photos[4].name
        here = GeoOrigin(*read_fix(photos[0])).to_enu(lat, lon, 0.0)  # the map's own origin
        xy = _positions(body)[:, :2]
        assert (np.linalg.norm(xy - here[:2], axis=1) <= 2.5).all()  # horizontal distance
        assert _post(client, b"", lat=lat, radius=2).status_code in (400, 422)
