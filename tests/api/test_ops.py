"""Health, readiness and metrics; readiness while the map loads or after it failed to."""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

import httpx
import pytest

from app.api.app import create_app
from app.settings import Settings
from tests.api.conftest import serve


def test_health(client: httpx.Client) -> None:
    r = client.get("/health")
    assert r.status_code == 200 and r.json() == {"status": "ok"}


def test_ready_reports_the_map(live: Any, client: httpx.Client) -> None:
    body = client.get("/ready").json()
    assert body["status"] == "ready" and body["map"] == "api-small"
    assert body["images"] >= 50 and body["descriptors"] > 1000
    assert body["read_only"] is False and body["pid"] == os.getpid()  # served in this process


def test_ready_means_kernels_ready_and_a_photo_localized(client: httpx.Client) -> None:
    warm = client.get("/ready").json()["warm_up"]
    assert warm["localized"] is True and warm["photo"].endswith(".png")
    kernels = warm["kernels"]
    assert kernels["ready"] >= 5  # Hessian responses, maxima, refinement, orientation, descriptors
    assert kernels["from_cache"] + kernels["compiled"] == kernels["ready"]


def test_warm_starts_the_service_once_and_localizes_a_photo(
    api_map_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from app.api.fill_caches import main

    code = main(argparse.Namespace(map=api_map_dir, timeout=300))
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["ready"]["status"] == "ready"
    assert out["ready"]["map"] == "api-small" and out["ready"]["warm_up"]["localized"]
    assert out["first_request"]["status"] == 200
    assert out["first_request"]["photo"] == out["ready"]["warm_up"]["photo"]


def test_metrics_count_requests_per_route(live: Any, client: httpx.Client) -> None:
    client.post("/localize", content=live.jpeg(7), headers={"content-type": "image/jpeg"})
    client.post("/localize", content=b"", headers={"content-type": "image/jpeg"})
    r = client.get("/metrics")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/plain")
    text = r.text
    assert 'vpr_requests_total{method="POST",route="/localize",status="200"}' in text
    assert 'vpr_requests_total{method="POST",route="/localize",status="400"}' in text
    assert 'vpr_request_seconds_bucket{le="0.5",method="POST",route="/localize"}' in text
    assert 'vpr_localize_total{map="api-small",outcome="localized"}' in text
    images = next(line for line in text.splitlines() if line.startswith("vpr_map_images{"))
    assert 'map="api-small"' in images
    assert float(images.split()[1]) >= 50


def test_ready_is_503_while_loading(small_map_dir: Path) -> None:
    settings = Settings(map=small_map_dir)
    # without its lifespan the loader never starts: the server stays "loading"
    with (
        serve(settings, wait_ready=False, lifespan="off") as url,
        httpx.Client(base_url=url) as client,
    ):
        r = client.get("/ready")
        assert r.status_code == 503 and r.json()["status"] == "loading"
        assert r.headers["retry-after"] == "5"
        assert client.get("/health").status_code == 200
        loc = client.post("/localize", content=b"x", headers={"content-type": "image/jpeg"})
        assert loc.status_code == 503 and "loading" in loc.json()["detail"]


def test_ready_is_503_when_the_map_is_broken(tmp_path: Path) -> None:
    (tmp_path / "manifest.json").write_text("{not json")
    app = create_app(Settings(map=tmp_path))
    with serve(Settings(map=tmp_path), wait_ready=False, app=app) as url:
        holder = app.state.holder
        deadline = time.time() + 30
        while holder.state == "loading" and time.time() < deadline:
            time.sleep(0.05)
        r = httpx.get(url + "/ready")
        assert r.status_code == 503 and r.json()["status"] == "failed"
        assert "manifest" in r.json()["detail"]
