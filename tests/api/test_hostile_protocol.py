"""Hostile clients at the HTTP level, against a real server on loopback with real sockets:
made-up methods, a bug's 500 on a keep-alive connection, admin requests without a token,
repeated form fields, half-closed sockets, oversized headers."""

from __future__ import annotations

import json
import socket
import time
import uuid
from typing import Any

import httpx
from fastapi import FastAPI

from tests.api.conftest import TOKEN, serve
from tests.api.test_hostile import _host_port, _read_all, _read_response


def _status(answer: bytes) -> int:
    return int(answer.split(b" ", 2)[1])


def _body(answer: bytes) -> dict[str, Any]:
    return json.loads(answer.partition(b"\r\n\r\n")[2])


# -- case 2: labels from a closed set --------------------------------------------------------
def test_made_up_methods_do_not_grow_the_metrics(live: Any) -> None:
    methods = [f"X{uuid.uuid4().hex[:10].upper()}" for _ in range(400)]
    with httpx.Client(base_url=live.url, timeout=30) as c:
        c.get("/metrics")  # its own label sets exist from now on
        sizes = []
        for batch in (methods[:200], methods[200:]):
            for m in batch:
                assert c.request(m, "/health").status_code == 405
            sizes.append(len(c.get("/metrics").content))
        text = c.get("/metrics").text
    assert not any(m in text for m in methods)
    assert 'vpr_requests_total{method="other",route="/health",status="405"} 400.0' in text
    assert abs(sizes[1] - sizes[0]) < 50  # 200 more made-up methods: no new label set


# -- case 7: a bug's 500 keeps the keep-alive connection usable ------------------------------
def test_an_unhandled_error_answers_json_500_and_the_connection_goes_on(live: Any) -> None:
    from app.api.app import create_app

    api: FastAPI = create_app(live.settings)

    @api.get("/boom")
    def boom() -> None:
        raise RuntimeError("a bug")

    with serve(live.settings, app=api) as url, socket.create_connection(_host_port(url)) as sock:
        sock.sendall(b"GET /boom HTTP/1.1\r\nHost: t\r\n\r\n")
        first = _read_response(sock, timeout=10)
        assert _status(first) == 500, first[:200]
        assert _body(first) == {"detail": "internal error; see the server log"}
        sock.sendall(b"GET /health HTTP/1.1\r\nHost: t\r\n\r\n")
        second = _read_response(sock, timeout=10)
        assert _status(second) == 200, second[:200]
        # a POST whose body the handler never read: the rest is discarded, the next is served
        sock.sendall(b"POST /boom HTTP/1.1\r\nHost: t\r\nContent-Length: 5\r\n\r\nhello")
        assert _status(_read_response(sock, timeout=10)) == 405
        sock.sendall(b"GET /health HTTP/1.1\r\nHost: t\r\n\r\n")
        assert _status(_read_response(sock, timeout=10)) == 200


# -- case 11: the admin token before the body ------------------------------------------------
def _many_fields(n: int) -> tuple[bytes, bytes]:
    boundary = b"b0undary"
    parts = b"".join(
        b"--" + boundary + b'\r\nContent-Disposition: form-data; name="f%d"\r\n\r\nv\r\n' % i
        for i in range(n)
    )
    return boundary, parts + b"--" + boundary + b"--\r\n"


def _admin_post(url: str, body: bytes, boundary: bytes, extra: bytes = b"") -> bytes:
    head = (
        b"POST /admin/references HTTP/1.1\r\nHost: t\r\nContent-Type: multipart/form-data; "
        b"boundary=" + boundary + b"\r\nContent-Length: %d\r\n" % len(body) + extra + b"\r\n"
    )
    with socket.create_connection(_host_port(url)) as sock:
        sock.sendall(head)
        if b"100-continue" not in extra:
            sock.sendall(body)  # the server answers at once, and discards the rest
        answer = _read_response(sock, timeout=10)
        sock.sendall(b"GET /health HTTP/1.1\r\nHost: t\r\n\r\n")  # the connection goes on
        if b"100-continue" not in extra:
            assert _status(_read_response(sock, timeout=10)) == 200
    return answer


def test_admin_request_without_a_token_is_refused_before_its_body(live: Any) -> None:
    boundary, body = _many_fields(10_000)
    answer = _admin_post(live.url, body, boundary)
    assert _status(answer) == 401, answer[:300]
    assert "missing admin token" in _body(answer)["detail"]
    assert b"www-authenticate: Bearer" in answer.lower().replace(b"bearer", b"Bearer")
    wrong = _admin_post(live.url, body, boundary, b"Authorization: Bearer nope\r\n")
    assert _status(wrong) == 401 and _body(wrong)["detail"] == "wrong admin token"


def test_expect_100_continue_without_a_token_hears_401_and_no_continue(live: Any) -> None:
    boundary, body = _many_fields(3)
    answer = _admin_post(live.url, body, boundary, b"Expect: 100-continue\r\n")
    assert answer.startswith(b"HTTP/1.1 401 "), answer[:200]
    assert b"100 Continue" not in answer
    with_token = f"Authorization: Bearer {TOKEN}\r\nExpect: 100-continue\r\n".encode()
    head = (
        b"POST /admin/references HTTP/1.1\r\nHost: t\r\nContent-Type: multipart/form-data; "
        b"boundary=" + boundary + b"\r\nContent-Length: %d\r\n" % len(body) + with_token + b"\r\n"
    )
    with socket.create_connection(_host_port(live.url)) as sock:
        sock.sendall(head)
        sock.settimeout(10)
        assert sock.recv(4096).startswith(b"HTTP/1.1 100 ")  # authenticated: go on
        sock.sendall(body)
        answer = _read_response(sock, timeout=30)
    assert _status(answer) == 422  # the form lacks image, x, y, z


def test_admin_disabled_is_403_before_the_body(live: Any) -> None:
    settings = live.settings.model_copy(update={"admin_token": None})
    boundary, body = _many_fields(10_000)
    with serve(settings) as url:
        answer = _admin_post(url, body, boundary)
    assert _status(answer) == 403 and "VPR_ADMIN_TOKEN" in _body(answer)["detail"]


# -- case 10: one field, one value -----------------------------------------------------------
def test_two_image_fields_are_refused(live: Any, admin: httpx.Client) -> None:
    a, b = live.jpeg(live.held_out[0]), live.jpeg(live.held_out[1])
    files = [("image", ("a.jpg", a, "image/jpeg")), ("image", ("b.jpg", b, "image/jpeg"))]
    r = httpx.post(f"{live.url}/localize", files=files, timeout=60)
    assert r.status_code == 400, r.text
    assert "'image' (2 times)" in r.json()["detail"]
    r = admin.post("/admin/references", files=files, data={"x": "0", "y": "0", "z": "0"})
    assert r.status_code == 400 and "'image' (2 times)" in r.json()["detail"], r.text
    one = [("image", ("a.jpg", a, "image/jpeg"))]
    r = admin.post("/admin/references", files=one, data={"x": ["0", "5"], "y": "0", "z": "0"})
    assert r.status_code == 400 and "'x' (2 times)" in r.json()["detail"], r.text
    total = admin.get("/admin/references").json()["total"]
    assert total == len(httpx.get(f"{live.url}/admin/references", headers=admin.headers)
                        .json()["items"])  # fmt: skip


# -- case 14: a half-closed socket still hears its answer ------------------------------------
def test_client_that_half_closes_after_its_request_gets_the_answer(live: Any) -> None:
    data = live.jpeg(live.held_out[1])
    head = (
        b"POST /localize HTTP/1.1\r\nHost: t\r\nContent-Type: image/jpeg\r\n"
        b"Content-Length: %d\r\n\r\n" % len(data)
    )
    with socket.create_connection(_host_port(live.url)) as sock:
        sock.sendall(head + data)
        sock.shutdown(socket.SHUT_WR)
        answer, _ = _read_all(sock, timeout=60)
    assert _status(answer) == 200, answer[:200]
    assert _body(answer)["localized"] is True
    assert b"connection: close" in answer.lower()


def test_client_that_half_closes_mid_request_is_let_go(live: Any) -> None:
    head = (
        b"POST /localize HTTP/1.1\r\nHost: t\r\nContent-Type: image/jpeg\r\n"
        b"Content-Length: 900\r\n\r\n"
    )
    with socket.create_connection(_host_port(live.url)) as sock:
        sock.sendall(head + b"\xff\xd8" + bytes(100))
        sock.shutdown(socket.SHUT_WR)
        answer, seconds = _read_all(sock, timeout=10)
    assert answer == b"" and seconds < 5
    assert httpx.get(f"{live.url}/health").status_code == 200


# -- also noted: headers are bounded ---------------------------------------------------------
def test_oversized_headers_are_refused_with_431(live: Any) -> None:
    big = {f"x-pad-{i}": "a" * 1000 for i in range(64)}  # 64 KB of headers
    r = httpx.get(f"{live.url}/health", headers=big, timeout=10)
    assert r.status_code == 431 and "16384 bytes" in r.json()["detail"]
    assert httpx.get(f"{live.url}/health", headers={"x-pad": "a" * 8000}).status_code == 200


# -- also noted: one comparison at a time ----------------------------------------------------
def test_a_second_comparison_while_one_runs_is_409_with_its_job_id(admin: httpx.Client) -> None:
    body = {"backends": ["emd"], "refusals": False}
    first = admin.post("/admin/compare", json=body)
    assert first.status_code == 202, first.text
    job = first.json()["job_id"]
    second = admin.post("/admin/compare", json=body)
    assert second.status_code == 409, second.text
    assert second.json()["job_id"] == job and "one runs at a time" in second.json()["detail"]
    while admin.get(f"/admin/jobs/{job}").json()["state"] in ("queued", "running"):
        time.sleep(0.1)
    third = admin.post("/admin/compare", json=body)
    assert third.status_code == 202
    while admin.get(f"/admin/jobs/{third.json()['job_id']}").json()["finished"] is None:
        time.sleep(0.1)
