"""Admin input validated like localize input, and writes that stay responsive during a rebuild.

Every refusal is a 422 that says what is wrong; no admin input gives a 500, and no name,
however spelled, reaches another reference's file.
"""

from __future__ import annotations

import hashlib
import time
import unicodedata
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from app.maps.store import open_map


def _add(admin: httpx.Client, photo: Path, **form: Any) -> httpx.Response:
    data = {"x": "1", "y": "2", "z": "3", **{k: str(v) for k, v in form.items()}}
    return admin.post("/admin/references", data=data,
                      files={"image": ("upload.png", photo.read_bytes(), "image/png")})  # fmt: skip


def _digests(map_dir: Path) -> dict[str, str]:
    return {
        p.relative_to(map_dir).as_posix(): hashlib.blake2b(p.read_bytes()).hexdigest()
        for p in sorted((map_dir / "images").rglob("*"))
        if p.is_file()
    }


ALIASES = ["./0001.png", "0002.png/", "0003.PNG", "0004.png/.", ".//0005.png",
           unicodedata.normalize("NFD", "0006.png")]  # fmt: skip


@pytest.mark.parametrize("name", ALIASES)
def test_a_name_aliasing_a_reference_is_refused(live: Any, admin: httpx.Client, name: str) -> None:
    before = _digests(live.map_dir)
    total = admin.get("/admin/references").json()["total"]
    r = _add(admin, live.photo(live.held_out[0]), name=name)
    assert r.status_code == 422, r.text
    assert "already exists in map" in r.json()["detail"]
    assert _digests(live.map_dir) == before  # no photo overwritten
    assert admin.get("/admin/references").json()["total"] == total


BAD_NAMES = {
    ".": "names no file",
    "/./": "names no file",
    "é" * 200: "400 bytes in UTF-8",
    "a/../0001.png": "'..'",
    "..": "'..'",
    "dir/.hidden.png": "must not start with '.'",
    "nul\x00.png": "contains",
    "back\\slash.png": "contains",
    " padded.png": "white space",
}


@pytest.mark.parametrize("name", list(BAD_NAMES))
def test_bad_names_are_422(live: Any, admin: httpx.Client, name: str) -> None:
    r = _add(admin, live.photo(live.held_out[0]), name=name)
    assert r.status_code == 422, r.text
    assert BAD_NAMES[name] in r.json()["detail"]


BAD_NUMBERS = {
    "sequence 2^63": ({"sequence": 2**63}, "sequence"),
    "sequence -1": ({"sequence": -1}, "sequence"),
    "x 1.7e308": ({"x": 1.7e308}, "VPR_MAX_COORDINATE"),
    "z -2e6": ({"z": -2e6}, "z = -2e+06"),
    "zero quaternion": ({"qw": 0, "qx": 0, "qy": 0, "qz": 0}, "not all zero"),
    "nan quaternion": ({"qw": "nan", "qx": 0, "qy": 0, "qz": 0}, "qw"),
    "partial quaternion": ({"qw": 1, "qx": 0}, "all four"),
}


@pytest.mark.parametrize("case", list(BAD_NUMBERS))
def test_bad_numbers_are_422(live: Any, admin: httpx.Client, case: str) -> None:
    form, words = BAD_NUMBERS[case]
    r = _add(admin, live.photo(live.held_out[0]), name=f"bad-{case}.png", **form)
    assert r.status_code == 422, r.text
    assert words in r.json()["detail"]


def test_huge_quaternion_is_stored_normalised(live: Any, admin: httpx.Client) -> None:
    r = _add(admin, live.photo(live.held_out[1]), name="huge-q.png", qw=1e308, qx=1e308,
             qy=0, qz=0)  # fmt: skip
    assert r.status_code == 201, r.text
    new_id = r.json()["id"]
    rec = open_map(live.map_dir).image(new_id)
    np.testing.assert_allclose(rec.orientation, [2**-0.5, 2**-0.5, 0, 0])
    assert admin.delete(f"/admin/references/{new_id}").status_code == 200


@pytest.mark.parametrize("path", ["/admin/references/9223372036854775808",
                                  "/admin/references/-1"])  # fmt: skip
def test_out_of_range_ids_are_422(admin: httpx.Client, path: str) -> None:
    r = admin.delete(path)
    assert r.status_code == 422 and "image_id" in r.json()["detail"]
    listed = admin.get("/admin/references", params={"offset": 2**64})
    assert listed.status_code == 422 and "offset" in listed.json()["detail"]


def _wait(admin: httpx.Client, url: str, timeout: float = 300) -> dict[str, Any]:
    deadline = time.time() + timeout
    while (job := admin.get(url).json())["state"] not in ("succeeded", "failed"):
        assert time.time() < deadline, job
        time.sleep(0.1)
    return job


def test_writes_during_a_rebuild_answer_at_once_and_are_carried(private: Any) -> None:
    headers = {"Authorization": f"Bearer {private.token}"}
    with httpx.Client(base_url=private.url, headers=headers, timeout=60) as admin:
        doomed = _add(admin, private.photo(private.held_out[0]), name="doomed.png").json()["id"]
        first = admin.post("/admin/index/rebuild")
        assert first.status_code == 202
        job_id, url = first.json()["job_id"], first.json()["url"]
        second = admin.post("/admin/index/rebuild")
        assert second.status_code == 409 and second.json()["job_id"] == job_id
        assert job_id in second.json()["detail"]
        seq = private.held_out[2]
        assert admin.get(url).json()["state"] in ("queued", "running")
        t0 = time.perf_counter()
        added = _add(admin, private.photo(seq), name="during.png", x=7, y=8, z=9)
        deleted = admin.delete(f"/admin/references/{doomed}")
        seconds, answered = time.perf_counter() - t0, time.time()
        assert added.status_code == 201 and deleted.status_code == 200, added.text
        assert seconds < 2.0
        job = _wait(admin, url)
        assert job["state"] == "succeeded", job["error"]
        assert job["finished"] > answered  # the writes did not wait for the rebuild
        rebuilt = open_map(private.map_dir)
        names = {rebuilt.image(int(i)).name for i in rebuilt.image_ids}
        assert "during.png" in names and "doomed.png" not in names
        assert [p.name for p in private.map_dir.glob("gen-*")] == [rebuilt.manifest["base"]]
        assert not list(private.map_dir.glob(".building-*"))
        jpeg = {"content-type": "image/jpeg"}
        r = admin.post("/localize", content=private.jpeg(seq), headers=jpeg)
        assert r.json()["matches"][0]["name"] == "during.png"


def _upload(admin: httpx.Client, photo: Path, filename: str, **form: Any) -> httpx.Response:
    """An add whose multipart body is written by hand, so that its file name reaches the
    server exactly as given (httpx would percent-encode a control character, leave out an
    empty one)."""
    fields = {"x": "1", "y": "2", "z": "3", **{k: str(v) for k, v in form.items()}}
    cut = b"vpr-test-boundary"
    body = b"".join(
        b"--" + cut + b'\r\nContent-Disposition: form-data; name="' + k.encode() + b'"\r\n\r\n'
        + v.encode() + b"\r\n"
        for k, v in fields.items()
    )  # fmt: skip
    body += (b"--" + cut + b'\r\nContent-Disposition: form-data; name="image"; filename="'
             + filename.encode() + b'"\r\nContent-Type: image/png\r\n\r\n'
             + photo.read_bytes() + b"\r\n--" + cut + b"--\r\n")  # fmt: skip
    headers = {"content-type": f"multipart/form-data; boundary={cut.decode()}"}
    return admin.post("/admin/references", content=body, headers=headers)


def test_an_upload_is_stored_under_its_file_name_once(live: Any, admin: httpx.Client) -> None:
    """Without a name field the upload's file name is the reference's name, normalised and
    answered; the same file sent again is refused, not stored twice under another name."""
    photo = live.photo(live.held_out[0])
    total = admin.get("/admin/references").json()["total"]
    first = _upload(admin, photo, "Gate.PNG")
    assert first.status_code == 201, first.text
    new_id, name = first.json()["id"], first.json()["name"]
    assert name == "Gate.PNG" and open_map(live.map_dir).image(new_id).name == name
    listed = admin.get("/admin/references", params={"limit": 1000}).json()["items"]
    assert [i["name"] for i in listed if i["id"] == new_id] == [name]
    try:
        for again in ("Gate.PNG", "./gate.png"):  # the same file, however spelled
            r = _upload(admin, photo, again)
            assert r.status_code == 422, r.text
            detail = r.json()["detail"]
            assert detail.startswith("a reference named 'Gate.PNG' already exists")
            assert f"(id {new_id})" in detail and "send another name" in detail
        renamed = _upload(admin, photo, "Gate.PNG", name="gate-2.png")  # the name field wins
        assert renamed.status_code == 201 and renamed.json()["name"] == "gate-2.png"
        assert admin.delete(f"/admin/references/{renamed.json()['id']}").status_code == 200
    finally:
        assert admin.delete(f"/admin/references/{new_id}").status_code == 200
    assert admin.get("/admin/references").json()["total"] == total


BAD_FILE_NAMES = {"../x.jpg": "'..'", ".hidden.jpg": "must not start with '.'",
                  "bell\x07.jpg": "contains", "": "no file name"}  # fmt: skip


@pytest.mark.parametrize("filename", list(BAD_FILE_NAMES))
def test_bad_file_names_are_422_not_renamed(live: Any, admin: httpx.Client, filename: str) -> None:
    before = _digests(live.map_dir)
    r = _upload(admin, live.photo(live.held_out[0]), filename)
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert BAD_FILE_NAMES[filename] in detail and "name field" in detail
    assert _digests(live.map_dir) == before
