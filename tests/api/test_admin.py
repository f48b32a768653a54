"""Admin API over the live server: token checks, references, rebuild, jobs, compare."""

from __future__ import annotations

import threading
import time
from typing import Any

import httpx
import pytest

from app.api.app import create_app
from app.api.deps import get_app_settings
from app.maps.store import open_map
from app.settings import Settings
from tests.api.conftest import serve

ENDPOINTS = [
    ("GET", "/admin/references"),
    ("POST", "/admin/references"),
    ("DELETE", "/admin/references/1"),
    ("POST", "/admin/index/rebuild"),
    ("GET", "/admin/jobs/0123456789abcdef"),
    ("GET", "/admin/jobs/0123456789abcdef/files/report.json"),
    ("POST", "/admin/compare"),
]


def _wait_job(admin: Any, url: str, timeout: float = 300) -> dict[str, Any]:
    deadline = time.time() + timeout
    while time.time() < deadline:
        job = admin.get(url).json()
        assert 0.0 <= job["progress"] <= 1.0
        if job["state"] in ("succeeded", "failed"):
            return job
        time.sleep(0.1)
    raise AssertionError(f"job {url} did not finish")


@pytest.mark.parametrize(("method", "path"), ENDPOINTS)
def test_admin_without_token_is_401(client: httpx.Client, method: str, path: str) -> None:
    r = client.request(method, path)
    assert r.status_code == 401, r.text
    assert r.headers["www-authenticate"] == "Bearer" and "token" in r.json()["detail"]


@pytest.mark.parametrize(("method", "path"), ENDPOINTS)
def test_admin_with_wrong_token_is_401(client: httpx.Client, method: str, path: str) -> None:
    r = client.request(method, path, headers={"Authorization": "Bearer wrong-token"})
    assert r.status_code == 401 and r.json()["detail"] == "wrong admin token"


@pytest.mark.parametrize(("method", "path"), ENDPOINTS)
def test_admin_disabled_without_configured_token_is_403(live: Any, method: str, path: str) -> None:
    app = create_app(Settings(map=live.map_dir), ref_map=open_map(live.map_dir))
    app.dependency_overrides[get_app_settings] = lambda: Settings(admin_token=None)
    with serve(live.settings, app=app) as url:
        r = httpx.request(method, url + path, headers={"Authorization": f"Bearer {live.token}"})
    assert r.status_code == 403 and "VPR_ADMIN_TOKEN" in r.json()["detail"]


def test_every_admin_route_is_behind_the_token(live: Any) -> None:
    """The check is the admin router's: any route under /admin, listed from the app's own
    spec (a route added later too), answers 401 without a token."""
    app = create_app(Settings(map=live.map_dir, admin_token=live.settings.admin_token),
                     ref_map=open_map(live.map_dir))  # fmt: skip
    fill = {"{image_id}": "1", "{job_id}": "0123456789abcdef", "{path}": "report.json"}
    routes = set()
    for path, ops in app.openapi()["paths"].items():
        for key, value in fill.items():
            path = path.replace(key, value)
        if path.startswith("/admin"):
            routes |= {(method.upper(), path) for method in ops}
    assert set(ENDPOINTS) <= routes
    with serve(live.settings, app=app) as url, httpx.Client(base_url=url) as tc:
        for method, path in sorted(routes):
            r = tc.request(method, path)
            assert r.status_code == 401, (method, path, r.text)
            assert r.json()["detail"].startswith("missing admin token")


def test_list_references_paginated(admin: httpx.Client) -> None:
    first = admin.get("/admin/references", params={"limit": 5}).json()
    assert first["offset"] == 0 and first["limit"] == 5 and len(first["items"]) == 5
    total = first["total"]
    rest = admin.get("/admin/references", params={"offset": 5, "limit": 1000}).json()
    assert len(rest["items"]) == total - 5
    ids = [i["id"] for i in first["items"] + rest["items"]]
    assert len(set(ids)) == total
    assert set(first["items"][0]) >= {"id", "name", "label", "position", "sequence"}
    assert admin.get("/admin/references", params={"limit": 0}).status_code == 422


def test_add_then_localize_finds_it(live: Any, admin: httpx.Client, client: httpx.Client) -> None:
    seq = live.held_out[1]
    photo = live.photo(seq)
    form = {"x": "1.5", "y": "-2.25", "z": "0.75", "label": "added", "name": "added-25.png"}
    r = admin.post("/admin/references", data=form,
                   files={"image": (photo.name, photo.read_bytes(), "image/png")})  # fmt: skip
    assert r.status_code == 201, r.text
    new_id = r.json()["id"]
    listed = admin.get("/admin/references", params={"limit": 1000}).json()["items"]
    assert any(i["id"] == new_id and i["label"] == "added" for i in listed)
    best = client.post("/localize", content=live.jpeg(seq),
                       headers={"content-type": "image/jpeg"}).json()["matches"][0]  # fmt: skip
    assert best["image_id"] == new_id
    assert best["position"] == {"x": 1.5, "y": -2.25, "z": 0.75}
    # durable: a fresh load of the map directory has it
    assert open_map(live.map_dir).image(new_id).name == "added-25.png"
    # the photo was registered 44 m from where it was taken: later tests of the shared map
    # would find its place ambiguous
    assert admin.delete(f"/admin/references/{new_id}").status_code == 200


def test_delete_reference(live: Any, admin: httpx.Client) -> None:
    photo = live.photo(live.held_out[0])
    r = admin.post("/admin/references", data={"x": "0", "y": "0", "z": "0"},
                   files={"image": ("d.png", photo.read_bytes(), "image/png")})  # fmt: skip
    new_id = r.json()["id"]
    d = admin.delete(f"/admin/references/{new_id}")
    assert d.status_code == 200 and d.json()["id"] == new_id
    ids = [i["id"] for i in admin.get("/admin/references", params={"limit": 1000}).json()["items"]]
    assert new_id not in ids
    again = admin.delete(f"/admin/references/{new_id}")
    assert again.status_code == 404 and str(new_id) in again.json()["detail"]


def test_references_are_listed_by_sequence_then_id(live: Any, admin: httpx.Client) -> None:
    """As the README says: acquisition order, so an add without ``sequence`` (0, unknown)
    comes first, not last; one with a later sequence comes last."""
    photo = live.photo(live.held_out[2]).read_bytes()
    added = []
    for name, extra in (("unsequenced.png", {}), ("late.png", {"sequence": "1000000"})):
        r = admin.post("/admin/references", data={"x": "0", "y": "0", "z": "0", **extra},
                       files={"image": (name, photo, "image/png")})  # fmt: skip
        assert r.status_code == 201, r.text
        added.append(r.json()["id"])
    try:
        items = admin.get("/admin/references", params={"limit": 1000}).json()["items"]
        assert items[0]["id"] == added[0] and items[-1]["id"] == added[1]
        keys = [(i["sequence"], i["id"]) for i in items]
        assert keys == sorted(keys)
    finally:
        for image_id in added:
            assert admin.delete(f"/admin/references/{image_id}").status_code == 200


@pytest.mark.parametrize(("path", "params", "name"), [
    ("/admin/references", {"limit": 1001}, "limit"),
    ("/admin/references", {"offset": -1}, "offset"),
])  # fmt: skip
def test_listing_limits_are_said(admin: httpx.Client, path: str, params: dict, name: str) -> None:
    r = admin.get(path, params=params)
    assert r.status_code == 422 and name in r.json()["detail"]


def test_k_above_20_is_said(live: Any, client: httpx.Client) -> None:
    r = client.post("/localize", params={"k": 21}, content=live.jpeg(live.held_out[0]),
                    headers={"content-type": "image/jpeg"})  # fmt: skip
    assert r.status_code == 422
    assert "k" in r.json()["detail"] and "20" in r.json()["detail"]


BAD_FORMS = {
    "nan x": ({"x": "nan", "y": "0", "z": "0"}, "x"),
    "inf y": ({"x": "0", "y": "inf", "z": "0"}, "y"),
    "text z": ({"x": "0", "y": "0", "z": "north"}, "z"),
    "missing z": ({"x": "0", "y": "0"}, "z"),
    "partial quaternion": ({"x": "0", "y": "0", "z": "0", "qw": "1"}, "qw"),
}


@pytest.mark.parametrize("case", list(BAD_FORMS))
def test_add_reference_bad_pose(live: Any, admin: httpx.Client, case: str) -> None:
    form, word = BAD_FORMS[case]
    photo = live.photo(3)
    r = admin.post("/admin/references", data=form,
                   files={"image": ("p.png", photo.read_bytes(), "image/png")})  # fmt: skip
    assert r.status_code == 422, r.text
    assert word in r.json()["detail"]


def test_add_reference_bad_image(admin: httpx.Client) -> None:
    r = admin.post("/admin/references", data={"x": "0", "y": "0", "z": "0"},
                   files={"image": ("p.png", b"not a png", "image/png")})  # fmt: skip
    assert r.status_code == 400 and "not a readable image" in r.json()["detail"]
    missing = admin.post("/admin/references", data={"x": "0", "y": "0", "z": "0"})
    assert missing.status_code == 422 and "image" in missing.json()["detail"]


def test_unknown_job_is_404(admin: httpx.Client) -> None:
    r = admin.get("/admin/jobs/doesnotexist")
    assert r.status_code == 404 and "no job" in r.json()["detail"]


def test_localize_keeps_answering_during_rebuild(
    live: Any, admin: httpx.Client, client: httpx.Client
) -> None:
    before = client.get("/ready").json()["generation"]
    r = admin.post("/admin/index/rebuild")
    assert r.status_code == 202
    url = r.json()["url"]
    statuses: list[int] = []
    during = [0]
    seen: list[dict[str, Any]] = []  # the job as polled
    done = threading.Event()

    def poll() -> None:
        headers = {"Authorization": f"Bearer {live.token}"}
        with httpx.Client(base_url=live.url, timeout=60, headers=headers) as c:
            while not done.is_set():
                seen.append(c.get(url).json())
                state = seen[-1]["state"]
                resp = c.post("/localize", content=live.jpeg(31),
                              headers={"content-type": "image/jpeg"})  # fmt: skip
                statuses.append(resp.status_code)
                if state == "running" and resp.status_code == 200 and resp.json()["localized"]:
                    during[0] += 1

    t = threading.Thread(target=poll)
    t.start()
    job = _wait_job(admin, url)
    done.set()
    t.join()
    assert job["state"] == "succeeded", job["error"]
    assert set(statuses) == {200} and during[0] >= 1
    assert job["result"]["generation"] > before
    assert admin.get("/ready").json()["generation"] == job["result"]["generation"]
    # progress over the whole rebuild, with its stage: 1 only at the end, never going back
    running = [j for j in seen if j["state"] == "running"]
    assert all(j["progress"] < 1 for j in running)
    assert [j["progress"] for j in seen] == sorted(j["progress"] for j in seen)
    stages = [j["stage"] for j in running if j["stage"] is not None]
    order = ["extract", "index", "calibrate"]
    assert "calibrate" in stages and stages == sorted(stages, key=order.index)
    assert min(j["progress"] for j in running if j["stage"] == "calibrate") >= 0.5
    assert job["progress"] == 1.0 and job["stage"] == "done"


def test_compare_unknown_backend(admin: httpx.Client) -> None:
    r = admin.post("/admin/compare", json={"backends": ["sift"]})
    assert r.status_code == 422
    assert "sift" in r.json()["detail"] and "valid backends" in r.json()["detail"]
