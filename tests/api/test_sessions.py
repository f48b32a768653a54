"""Robot sessions over a real loopback server: tracks, their routes, limits and failures."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from app.settings import Settings
from tests.api.conftest import Live, serve


def _frame(client: httpx.Client, live: Live, seq: int, **params: object) -> httpx.Response:
    return client.post(
        "/localize", content=live.jpeg(seq), params=params, headers={"content-type": "image/jpeg"}
    )


def test_a_session_tracks_its_frames(live: Live, client: httpx.Client) -> None:
    sid = "walk-1"
    frames = list(range(11, 19))
    tracks = []
    for n, seq in enumerate(frames, start=1):
        r = _frame(client, live, seq, session=sid)
        assert r.status_code == 200, r.text
        body = r.json()
        tr = body["track"]
        assert tr["frames"] == n and tr["restarted"] is False and tr["reason"] is None
        assert 0.0 <= tr["confidence"] <= 1.0 and 0.0 <= tr["on_map"] <= 1.0
        assert body["timing_ms"]["track"] is not None and body["timing_ms"]["track"] >= 0
        tracks.append(tr)
    last = tracks[-1]
    assert last["localized"] is True
    assert abs(int(last["name"][:4]) - frames[-1]) <= 1
    assert set(last["position"]) == {"x", "y", "z"}
    # a covariance an EKF can take: 3x3, symmetric, positive definite
    cov = np.array(last["covariance"]).reshape(3, 3)
    np.testing.assert_allclose(cov, cov.T)
    assert np.linalg.eigvalsh(cov).min() > 0
    if body["localized"]:
        place = np.array(body["estimate"]["covariance"]).reshape(3, 3)
        assert np.linalg.eigvalsh(place).min() > 0
    # the per-frame answer is unchanged by the session
    plain = _frame(client, live, frames[-1]).json()
    assert plain["track"] is None
    assert plain["matches"][0]["name"] == body["matches"][0]["name"]

    got = client.get(f"/sessions/{sid}")
    assert got.status_code == 200, got.text
    info = got.json()
    assert info["id"] == sid and info["frames"] == len(frames) and info["current"] is True
    assert info["map"]["name"] == "api-small"
    assert info["belief"]["track"]["name"] == last["name"]
    assert info["belief"]["top"][0]["name"] == last["name"]
    # the places listed are disjoint: their probabilities add up to at most on_map
    listed = sum(p["probability"] for p in info["belief"]["top"])
    assert listed <= info["belief"]["on_map"] + 1e-6 <= 1 + 1e-6
    assert 0 < info["expires_in_s"] <= live.settings.session_ttl_s
    assert 0 < info["state_bytes"] < 1_000_000

    assert client.delete(f"/sessions/{sid}").json() == {"id": sid, "deleted": True}
    for r in (client.get(f"/sessions/{sid}"), client.delete(f"/sessions/{sid}")):
        assert r.status_code == 404 and "no session" in r.json()["detail"]
    again = _frame(client, live, 20, session=sid).json()["track"]
    assert again["frames"] == 1  # a deleted session starts afresh


@pytest.mark.parametrize(
    "params",
    [
        {"session": "bad id"},
        {"session": "x" * 65},
        {"session": ""},
        {"session": "a/b"},
        {"session": "ok", "dx": 1.0},
        {"dx": 1.0, "dy": 0.0, "dz": 0.0},
        {"session": "ok", "dx": "inf", "dy": 0, "dz": 0},
        {"session": "ok", "dx": 1e9, "dy": 0, "dz": 0},
    ],
)
def test_bad_session_parameters_are_422(
    live: Live, client: httpx.Client, params: dict[str, Any]
) -> None:
    r = _frame(client, live, 12, **params)
    assert r.status_code == 422, r.text
    assert isinstance(r.json()["detail"], str) and r.json()["detail"]


@pytest.mark.parametrize("path", ["/sessions/bad%20id", "/sessions/" + "y" * 65])
def test_session_routes_refuse_bad_ids(client: httpx.Client, path: str) -> None:
    for r in (client.get(path), client.delete(path)):
        assert r.status_code == 422 and isinstance(r.json()["detail"], str)


def test_odometry_moves_the_track(live: Live, client: httpx.Client) -> None:
    r = _frame(client, live, 30, session="odo", dx=0.0, dy=0.0, dz=0.0)
    assert r.status_code == 200 and r.json()["track"]["frames"] == 1
    r = _frame(client, live, 31, session="odo", dx=0.5, dy=-0.2, dz=0.0)
    assert r.status_code == 200 and r.json()["track"]["frames"] == 2


@pytest.fixture(scope="module")
def short(api_map_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Live]:
    """A server that keeps two sessions for one second (in SQLite, as with workers)."""
    settings = Settings(
        map=api_map_dir,
        session_ttl_s=1.0,
        max_sessions=2,
        session_dir=tmp_path_factory.mktemp("sessions"),
        jobs_dir=tmp_path_factory.mktemp("short-jobs"),
    )
    with serve(settings) as url:
        yield Live(url, api_map_dir, Path("."), settings)


def test_sessions_expire_and_the_least_recent_goes_first(
    short: Live, live: Live, client: httpx.Client
) -> None:
    data = live.jpeg(12)
    with httpx.Client(base_url=short.url, timeout=60) as c:

        def send(sid: str) -> None:
            r = c.post(
                "/localize",
                content=data,
                params={"session": sid},
                headers={"content-type": "image/jpeg"},
            )
            assert r.status_code == 200, r.text

        send("s1")
        send("s2")
        send("s1")  # s2 is now the least recently seen
        send("s3")
        assert c.get("/sessions/s2").status_code == 404
        assert c.get("/sessions/s1").json()["frames"] == 2
        assert c.get("/sessions/s3").status_code == 200
        time.sleep(1.3)
        assert c.get("/sessions/s3").status_code == 404  # idle past VPR_SESSION_TTL_S


def test_a_map_change_starts_every_session_over(private: Live) -> None:
    headers = {"Authorization": f"Bearer {private.token}"}
    with httpx.Client(base_url=private.url, timeout=60) as c:

        def frame(seq: int) -> dict[str, Any]:
            r = c.post(
                "/localize",
                content=private.jpeg(seq),
                params={"session": "m"},
                headers={"content-type": "image/jpeg"},
            )
            assert r.status_code == 200, r.text
            return r.json()

        frame(20)
        before = frame(21)
        assert before["track"]["frames"] == 2
        added = c.post(
            "/admin/references",
            headers=headers,
            files={"image": ("0025.png", private.photo(25).read_bytes(), "image/png")},
            data={"x": "0", "y": "0", "z": "1.6", "label": "held-out"},
        )
        assert added.status_code == 201, added.text
        assert c.get("/sessions/m").json()["current"] is False
        after = frame(22)
        assert after["map"]["generation"] > before["map"]["generation"]
        tr = after["track"]
        assert tr["restarted"] is True and tr["frames"] == 1
        assert "map changed" in tr["reason"]
        nxt = frame(23)["track"]
        assert nxt["restarted"] is False and nxt["frames"] == 2
        info = c.get("/sessions/m").json()
        assert info["current"] is True and info["total_frames"] == 4


def test_a_sure_session_searches_near_its_track_and_lets_go_when_that_fails(
    live: Live, client: httpx.Client
) -> None:
    """Once the track says localized, the next frame's candidates are the references near
    it (``prior.source == "session"``); a frame from across the map, answered with that
    prior, does not localize, and the frame after it is searched over the whole map again."""
    sid = "prior-walk"
    bodies = [_frame(client, live, seq, session=sid).json() for seq in range(11, 19)]
    sure = [i for i, b in enumerate(bodies) if b["track"]["localized"]]
    assert sure, [b["track"]["confidence"] for b in bodies]
    after = bodies[sure[0] + 1 :]
    assert after and all(b["prior"] and b["prior"]["source"] == "session" for b in after)
    for b in after:
        centre = np.array([b["prior"]["centre"][k] for k in "xyz"])
        for m in b["matches"]:
            p = np.array([m["position"][k] for k in "xyz"])
            assert np.linalg.norm(p - centre) <= b["prior"]["radius"] + 1e-9
    assert all(b["localized"] for b in after[-2:])
    # carried to the far side of the map
    far = _frame(client, live, 45, session=sid).json()
    assert far["prior"] is not None and far["prior"]["source"] == "session"
    assert not far["localized"]
    again = _frame(client, live, 46, session=sid).json()
    assert again["prior"] is None  # the whole map is searched again
    # without a session no prior is invented
    assert _frame(client, live, 12).json()["prior"] is None
