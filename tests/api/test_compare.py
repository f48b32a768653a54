"""POST /admin/compare on a real server: the job writes the files `python -m app evaluate`
writes for the same map, to the digit (timings aside)."""

from __future__ import annotations

import csv
import io
import json
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from pydantic import SecretStr

from app.cli import main as cli_main
from app.settings import Settings
from tests.api.conftest import serve

TOKEN = "compare-token-5678"
TIMING_COLUMNS = {"query_ms", "query_ms_mean", "query_ms_median", "query_ms_p95",
                  "query_ms_first10_mean", "prepare_s"}  # fmt: skip
OPTIONS = {"backends": ["surf", "icp_bp", "emd"], "icp_variants": [], "refusals": False}


@pytest.fixture(scope="module")
def admin3d(
    small_map_dir: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[httpx.Client]:
    """An admin client of a server on the small scene's map (which has 3D points)."""
    settings = Settings(
        map=small_map_dir, admin_token=SecretStr(TOKEN), jobs_dir=tmp_path_factory.mktemp("jobs")
    )
    with serve(settings) as url:
        headers = {"Authorization": f"Bearer {TOKEN}"}
        with httpx.Client(base_url=url, timeout=120, headers=headers) as c:
            yield c


def _wait(admin: httpx.Client, url: str) -> dict[str, Any]:
    seen: list[float] = []
    deadline = time.time() + 300
    while time.time() < deadline:
        job = admin.get(url).json()
        seen.append(job["progress"])
        if job["state"] in ("succeeded", "failed"):
            assert seen == sorted(seen), seen
            return job
        time.sleep(0.1)
    raise AssertionError(f"job {url} did not finish")


def _without_timings(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _without_timings(v) for k, v in value.items() if k not in TIMING_COLUMNS}
    if isinstance(value, list):
        return [_without_timings(v) for v in value]
    return value


def _csv_rows(text: str) -> list[dict[str, str]]:
    return [_without_timings(r) for r in csv.DictReader(io.StringIO(text))]


def _md_without_table8(text: str) -> str:
    head, _, rest = text.partition("## Table 8")
    return head + rest.partition("\n## ")[2]


def test_compare_job_matches_the_cli(
    admin3d: httpx.Client, small_map_dir: Path, tmp_path: Path
) -> None:
    r = admin3d.post("/admin/compare", json=OPTIONS)
    assert r.status_code == 202, r.text
    job = _wait(admin3d, r.json()["url"])
    assert job["state"] == "succeeded", job["error"]
    assert job["result"]["runs"] == ["surf", "icp_bp", "emd"]
    files = {u.rsplit("/files/", 1)[1]: u for u in job["files"]}
    out = tmp_path / "cli"
    code = cli_main(["evaluate", "--map", str(small_map_dir), "--out", str(out), "--backends",
                     "surf,icp_bp,emd", "--icp-variants", "none", "--no-refusal",
                     "--no-progress"])  # fmt: skip
    assert code == 0
    cli_files = sorted(p.name for p in out.iterdir())
    assert sorted(files) == cli_files == sorted(job["result"]["files"])
    for name, url in files.items():
        got = admin3d.get(url)
        assert got.status_code == 200, name
        mine = (out / name).read_bytes()
        if name.endswith(".csv"):
            assert _csv_rows(got.text) == _csv_rows(mine.decode()), name
        elif name.endswith(".json"):
            assert _without_timings(got.json()) == _without_timings(json.loads(mine)), name
        elif name.endswith(".md"):
            assert _md_without_table8(got.text) == _md_without_table8(mine.decode())
        else:  # the figures: the same data drawn the same way
            assert got.content == mine, name
    report = admin3d.get(files["report.json"]).json()
    assert report["backends"]["surf"]["n1_n2_accuracy"] >= 0.9
    escape = admin3d.get(f"/admin/jobs/{job['id']}/files/..%2F..%2Fetc%2Fpasswd")
    assert escape.status_code == 404


def test_compare_rejects_what_it_cannot_run(admin3d: httpx.Client, admin: httpx.Client) -> None:
    bad = admin3d.post("/admin/compare", json={"backends": ["surf"], "icp_variants": ["pca"]})
    assert bad.status_code == 422 and "pca" in bad.json()["detail"]
    # the live server's map has no 3D points: ICP-BP cannot run there, said before any job
    no_points = admin.post("/admin/compare", json={"backends": ["emd", "icp_bp"]})
    assert no_points.status_code == 422 and "no 3D points" in no_points.json()["detail"]
    empty = admin3d.post("/admin/compare", json={"backends": []})
    assert empty.status_code == 422


def test_without_matplotlib_everything_but_the_figures_is_written(
    admin3d: httpx.Client,
    small_map_dir: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """As in the container image, which leaves the 'figures' extra out: the job and the
    command succeed with the tables, CSVs and figures.json, and say why there is no PNG."""
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # `import matplotlib` fails
    r = admin3d.post("/admin/compare", json={**OPTIONS, "backends": ["emd"]})
    assert r.status_code == 202, r.text
    job = _wait(admin3d, r.json()["url"])
    assert job["state"] == "succeeded", job["error"]
    names = sorted(u.rsplit("/files/", 1)[1] for u in job["files"])
    assert "report.json" in names and "figures.json" in names and "table7.csv" in names
    assert not [n for n in names if n.endswith(".png")]
    report = admin3d.get(f"{r.json()['url']}/files/report.json").json()
    assert "pip install 'vpr-localize[figures]'" in report["figures_missing"]
    assert report["figures"] == [] and report["backends"]["emd"]["n_queries"] > 0
    md = admin3d.get(f"{r.json()['url']}/files/report.md").text
    assert "PNG figures left out" in md and ".png" not in md
    out = tmp_path / "cli"
    code = cli_main(["evaluate", "--map", str(small_map_dir), "--out", str(out), "--backends",
                     "emd", "--icp-variants", "none", "--no-refusal", "--no-progress"])  # fmt: skip
    assert code == 0
    assert sorted(p.name for p in out.iterdir()) == names
    assert "note: PNG figures left out" in capsys.readouterr().err


@pytest.mark.parametrize("content_type", ["application/x-www-form-urlencoded", None])
def test_a_json_body_without_its_header_is_told_which_header(
    admin: httpx.Client, content_type: str | None
) -> None:
    """``curl -d '{...}'`` sends the form type: the answer names the header to send."""
    headers = {"Content-Type": content_type} if content_type else {}
    r = admin.post("/admin/compare", content=b'{"backends": ["surf"]}', headers=headers)
    assert r.status_code == 422
    detail = r.json()["detail"]
    assert "Content-Type: application/json" in detail
    assert (content_type or "no Content-Type") in detail
    ok_but_wrong = admin.post("/admin/compare", json={"backends": "surf"})  # JSON, wrong shape
    assert ok_but_wrong.status_code == 422 and "Content-Type" not in ok_but_wrong.json()["detail"]
