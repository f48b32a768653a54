"""Several maps in one server (VPR_MAPS) over a real loopback server: each answers from its
own map, with its own generation, admin routes and sessions; one rebuilds while the other
answers; unknown names and bad VPR_MAPS values."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from pydantic import SecretStr

from app.api.map_set import MapSet
from app.api.map_specs import MapsSettingError, map_specs
from app.settings import Settings
from tests.api.conftest import TOKEN, Live, serve

AUTH = {"Authorization": f"Bearer {TOKEN}"}
JPEG = {"content-type": "image/jpeg"}


@pytest.fixture(scope="module")
def two_maps(
    api_map_dir: Path, tiny_map_dir: Path, tmp_path_factory: pytest.TempPathFactory
) -> tuple[Path, Path]:
    """Writable copies: ``a`` (the API map: photos but the held-out ones), ``b`` (ten even
    photos: quick to rebuild)."""
    root = tmp_path_factory.mktemp("two-maps")
    a, b = root / "a", root / "b"
    shutil.copytree(api_map_dir, a)
    shutil.copytree(tiny_map_dir, b)
    return a, b


@pytest.fixture(scope="module")
def multi(
    two_maps: tuple[Path, Path], small_scene_dir: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Live]:
    a, b = two_maps
    settings = Settings(
        maps=f"a={a},b={b}", admin_token=SecretStr(TOKEN), jobs_dir=tmp_path_factory.mktemp("j")
    )
    with serve(settings) as url:
        yield Live(url, a, small_scene_dir, settings)


@pytest.fixture()
def http(multi: Live) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=multi.url, timeout=60, headers=AUTH) as c:
        yield c


def _maps(http: httpx.Client) -> dict[str, dict[str, Any]]:
    r = http.get("/maps")
    assert r.status_code == 200, r.text
    return {m["name"]: m for m in r.json()["maps"]}


def _localize(http: httpx.Client, live: Live, seq: int, **params: object) -> httpx.Response:
    return http.post("/localize", content=live.jpeg(seq), params=params, headers=JPEG)


def test_get_maps_lists_both_with_their_own_counts(multi: Live, http: httpx.Client) -> None:
    body = http.get("/maps").json()
    assert body["map_required"] is True
    assert [m["name"] for m in body["maps"]] == ["a", "b"]
    maps = _maps(http)
    assert all(m["ready"] and m["state"] == "ready" and not m["read_only"] for m in maps.values())
    assert maps["a"]["references"] > maps["b"]["references"] > 0
    ready = http.get("/ready").json()
    assert ready["status"] == "ready" and ready["maps"] == ["a", "b"]
    one = http.get("/ready", params={"map": "b"}).json()
    assert one["map"] == "b" and one["images"] == maps["b"]["references"]


def test_answers_come_from_the_map_named(multi: Live, http: httpx.Client) -> None:
    on_a = _localize(http, multi, 7, map="a")
    on_b = _localize(http, multi, 7, map="b")
    assert on_a.status_code == on_b.status_code == 200, (on_a.text, on_b.text)
    assert on_a.json()["map"]["name"] == "a" and on_b.json()["map"]["name"] == "b"
    assert on_a.json()["matches"][0]["name"] == "0007.png"  # photo 7 is in a
    assert all(int(m["name"][:4]) % 2 == 0 for m in on_b.json()["matches"])  # b: even only
    text = http.get("/metrics").text
    assert 'vpr_localize_total{map="a",outcome="localized"}' in text
    assert 'vpr_map_generation{map="b"}' in text


def test_no_map_named_among_several_is_400_listing_them(multi: Live, http: httpx.Client) -> None:
    for r in (
        _localize(http, multi, 7),
        http.get("/admin/references"),
        http.post("/admin/index/rebuild"),
        http.get("/sessions/s1"),
    ):
        assert r.status_code == 400, r.text
        assert "?map=" in r.json()["detail"] and "a, b" in r.json()["detail"]


@pytest.mark.parametrize(
    ("method", "path"),
    [
        ("POST", "/localize"),
        ("GET", "/ready"),
        ("GET", "/sessions/s1"),
        ("DELETE", "/sessions/s1"),
        ("GET", "/admin/references"),
        ("POST", "/admin/index/rebuild"),
        ("POST", "/admin/compare"),
        ("DELETE", "/admin/references/1"),
    ],
)
def test_a_map_not_served_is_404_naming_the_served(
    multi: Live, http: httpx.Client, method: str, path: str
) -> None:
    content = multi.jpeg(7) if path == "/localize" else None
    r = http.request(method, path, params={"map": "floor9"}, content=content, headers=JPEG)
    assert r.status_code == 404, r.text
    detail = r.json()["detail"]
    assert "'floor9' is not served" in detail and "a, b" in detail


def test_an_add_changes_only_its_maps_generation(multi: Live, http: httpx.Client) -> None:
    before = _maps(http)
    photo = multi.photo(multi.held_out[0])
    form = {"x": "0", "y": "0", "z": "0", "name": "added-a.png"}
    r = http.post("/admin/references", params={"map": "a"}, data=form,
                  files={"image": (photo.name, photo.read_bytes(), "image/png")})  # fmt: skip
    assert r.status_code == 201, r.text
    after = _maps(http)
    assert after["a"]["generation"] > before["a"]["generation"]
    assert after["a"]["references"] == before["a"]["references"] + 1
    assert after["b"]["generation"] == before["b"]["generation"]
    assert after["b"]["references"] == before["b"]["references"]
    listed = http.get("/admin/references", params={"map": "b", "limit": 1000}).json()["items"]
    assert all(i["name"] != "added-a.png" for i in listed)
    gone = http.delete(f"/admin/references/{r.json()['id']}", params={"map": "a"})
    assert gone.status_code == 200, gone.text


def test_one_map_rebuilds_while_the_other_answers(multi: Live, http: httpx.Client) -> None:
    before = _maps(http)
    r = http.post("/admin/index/rebuild", params={"map": "b"})
    assert r.status_code == 202, r.text
    job_id = r.json()["job_id"]
    assert _maps(http)["b"]["rebuilding"] == job_id
    statuses, during = [], 0
    deadline = time.time() + 120
    while time.time() < deadline:
        job = http.get(f"/admin/jobs/{job_id}").json()
        if job["finished"] is not None:
            break
        answer = _localize(http, multi, 31, map="a")
        statuses.append(answer.status_code)
        during += answer.status_code == 200 and answer.json()["localized"]
        time.sleep(0.2)  # a robot's pace: the rebuild, at lower priority, gets the cores too
    assert job["state"] == "succeeded", job["error"]
    assert job["map"] == "b"
    assert set(statuses) == {200} and during >= 1
    after = _maps(http)
    assert after["b"]["generation"] == job["result"]["generation"] > before["b"]["generation"]
    assert after["a"]["generation"] == before["a"]["generation"]
    assert http.get(f"/admin/jobs/{job_id}", params={"map": "b"}).status_code == 200
    other = http.get(f"/admin/jobs/{job_id}", params={"map": "a"})
    assert other.status_code == 404 and "map 'b'" in other.json()["detail"]


def test_sessions_are_per_map(multi: Live, http: httpx.Client) -> None:
    sid = "two-maps-walk"
    for seq in (11, 12):
        r = _localize(http, multi, seq, map="a", session=sid)
        assert r.status_code == 200, r.text
    r = _localize(http, multi, 13, map="b", session=sid)
    assert r.json()["track"]["frames"] == 1 and r.json()["track"]["restarted"] is False
    on_a = http.get(f"/sessions/{sid}", params={"map": "a"}).json()
    on_b = http.get(f"/sessions/{sid}", params={"map": "b"}).json()
    assert on_a["frames"] == 2 and on_a["map"]["name"] == "api-small"
    assert on_b["frames"] == 1 and on_b["map"]["name"] == "tiny"
    r = _localize(http, multi, 13, map="a", session=sid)
    assert r.json()["track"]["frames"] == 3  # frames on b did not move a's track
    assert http.delete(f"/sessions/{sid}", params={"map": "b"}).status_code == 200
    assert http.get(f"/sessions/{sid}", params={"map": "a"}).status_code == 200
    assert http.get(f"/sessions/{sid}", params={"map": "b"}).status_code == 404


def test_one_map_may_be_named_or_not(live: Live) -> None:
    with httpx.Client(base_url=live.url, timeout=60) as c:
        body = c.get("/maps").json()
        assert body["map_required"] is False and [m["name"] for m in body["maps"]] == ["api-small"]
        for params in ({}, {"map": "api-small"}):
            r = c.post("/localize", content=live.jpeg(7), params=params, headers=JPEG)
            assert r.status_code == 200 and r.json()["map"]["name"] == "api-small"
        r = c.post("/localize", content=live.jpeg(7), params={"map": "b"}, headers=JPEG)
        assert r.status_code == 404 and "api-small" in r.json()["detail"]


def test_each_maps_sessions_have_their_own_file(two_maps: tuple[Path, Path], tmp_path: Path
                                                ) -> None:  # fmt: skip
    a, b = two_maps
    settings = Settings(maps=f"a={a},b={b}", session_dir=tmp_path)
    maps = MapSet.of(*map_specs(settings), settings)
    paths = [getattr(s.sessions.store, "path", None) for s in maps.served]
    assert paths == [tmp_path / "maps" / n / "sessions.sqlite" for n in ("a", "b")]


def _specs_error(tmp_path: Path, value: str, **more: Any) -> str:
    with pytest.raises(MapsSettingError) as err:
        map_specs(Settings(maps=value, **more))
    return str(err.value)


def test_folder_of_maps(two_maps: tuple[Path, Path], tmp_path: Path) -> None:
    specs, several = map_specs(Settings(maps=str(two_maps[0].parent), maps_read_only="b"))
    assert several and [(s.name, s.read_only) for s in specs] == [("a", False), ("b", True)]
    (tmp_path / "empty" / "not-a-map").mkdir(parents=True)
    assert "holds no map" in _specs_error(tmp_path, str(tmp_path / "empty"))


@pytest.mark.parametrize(
    ("value", "expected"),
    [
        ("", "VPR_MAPS is empty"),
        ("a={a},a={b}", "names map 'a' twice"),
        ("a={a},b={a}", "as both 'a' and 'b'"),
        ("a={a},b={missing}", "is not a folder"),
        ("a={a},b={empty}", "manifest.json missing"),
        ("a={a},,b={b}", "empty entry"),
        ("a={a},{b}", "is not name=dir"),
        ("=x", "is not name=dir"),
        ("bad name={a}", "is not 1-64"),
        ("{missing}", "is not a folder; give VPR_MAPS=name=dir"),
    ],
)
def test_bad_vpr_maps_values_say_what_is_wrong(
    two_maps: tuple[Path, Path], tmp_path: Path, value: str, expected: str
) -> None:
    a, b = two_maps
    (tmp_path / "empty").mkdir()
    value = value.format(a=a, b=b, missing=tmp_path / "missing", empty=tmp_path / "empty")
    assert expected in _specs_error(tmp_path, value)


def test_vpr_maps_beside_vpr_map_or_an_unknown_read_only_name(two_maps: tuple[Path, Path],
                                                              tmp_path: Path) -> None:  # fmt: skip
    a, b = two_maps
    assert "both set" in _specs_error(tmp_path, f"a={a}", map=b)
    assert "names c, not served" in _specs_error(tmp_path, f"a={a}", maps_read_only="c")


def test_serve_refuses_a_bad_vpr_maps_without_a_traceback(two_maps: tuple[Path, Path]) -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("VPR_")}
    env["VPR_MAPS"] = f"a={two_maps[0]},a={two_maps[1]}"
    root = Path(__file__).resolve().parents[2]
    done = subprocess.run([sys.executable, "-m", "app", "serve", "--port", "0"], cwd=root,
                          env=env, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert done.returncode == 2
    assert "names map 'a' twice" in done.stderr and "Traceback" not in done.stderr


def test_the_client_names_its_map(multi: Live, capsys: pytest.CaptureFixture[str]) -> None:
    import argparse
    import json

    from app.client import cmd_localize

    args = argparse.Namespace(image=multi.photo(9), url=multi.url, k=2, backend="surf")
    assert cmd_localize(args) == 1 and "?map=" in capsys.readouterr().out
    args.map_name = "b"
    assert cmd_localize(args) == 0
    assert json.loads(capsys.readouterr().out)["map"]["name"] == "b"


def test_a_bag_replays_on_the_map_named(
    multi: Live, scene_recording: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``client replay-bag --map``: the frames go to that map (and its session); without a
    name among several maps, or with a name not served, nothing is sent or written."""
    import json

    from rosbags.highlevel import AnyReader

    from app.bags.record import record_bag
    from app.cli import main

    rec, _ = scene_recording(3)
    bag = record_bag(tmp_path / "run", rec, "mcap")
    base = ["client", "replay-bag", str(bag), "--image-topic", "/camera/image_raw/compressed",
            "--session", "floor-b", "--url", multi.url, "--rate", "0"]  # fmt: skip
    assert main([*base, "--out", str(tmp_path / "none")]) == 2
    assert "serves several maps (a, b); name one with --map" in capsys.readouterr().err
    assert main([*base, "--out", str(tmp_path / "none"), "--map", "c"]) == 2
    assert "serves no map 'c'" in capsys.readouterr().err
    assert not (tmp_path / "none").exists()
    assert main([*base, "--out", str(tmp_path / "b"), "--map", "b"]) == 0
    assert "frames 3" in capsys.readouterr().out
    with AnyReader([tmp_path / "b"]) as reader:
        bodies = [json.loads(reader.deserialize(raw, c.msgtype).data)
                  for c, _, raw in reader.messages() if c.topic == "/vpr/answer"]  # fmt: skip
    assert len(bodies) == 3 and {b["map"]["name"] for b in bodies} == {"b"}
    assert bodies[-1]["track"]["frames"] == 3  # one session on map b
