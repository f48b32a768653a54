"""``python -m app warm [--map MAPDIR]``: fill the caches a first start and request need.

At install or image build time it does what a first start and its first request do: it
builds the default map when no map is given (as ``serve`` would), starts the service in this
process on a loopback port exactly as ``serve`` does, waits for ``/ready`` (which runs
``app.api.readiness.warm_up``) and sends a map photo through ``POST /localize``. The kernels are
then in numba's on-disk cache and every module a start and a request import has its bytecode
(unless PYTHONDONTWRITEBYTECODE is set), so no user's request pays for them. It prints a JSON
summary and exits 1 when the map cannot be served.
"""

from __future__ import annotations

import argparse
import json
import socket
import threading
import time
from pathlib import Path
from typing import Any


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--map", type=Path, default=None, help="map (default: VPR_MAP, else default)")
    p.add_argument(
        "--timeout", type=float, default=1800.0, help="seconds to wait for /ready (default 1800)"
    )


def main(args: argparse.Namespace) -> int:
    import httpx
    import uvicorn

    from app.api.app import create_app
    from app.api.serve import configure_logging, uvicorn_options
    from app.settings import Settings

    settings = Settings(**({"map": args.map} if args.map is not None else {}))
    configure_logging("warning")  # the summary says it all; warnings (a cold cache) still show
    if settings.map is None and not settings.map_read_only:
        from app.localize.prepare import ensure_default_map

        ensure_default_map(bar=True)  # with bars here; the server then finds it built
    t0 = time.perf_counter()
    api = create_app(settings)
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    url = f"http://127.0.0.1:{sock.getsockname()[1]}"
    config = uvicorn.Config(api, log_level="warning", lifespan="on", **uvicorn_options())
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    out: dict[str, Any] = {"url": url}
    try:
        with httpx.Client(base_url=url, timeout=120) as client:
            ready = _wait_ready(client, args.timeout)
            out["ready_s"] = round(time.perf_counter() - t0, 2)
            out["ready"] = ready
            if ready.get("status") == "ready":
                holder = api.state.holder
                photo = holder.path / "images" / holder.warm_up_result["photo"]
                t1 = time.perf_counter()
                r = client.post("/localize", files={"image": (photo.name, photo.read_bytes())})
                out["first_request"] = {
                    "photo": photo.name,
                    "status": r.status_code,
                    "ms": round((time.perf_counter() - t1) * 1e3, 1),
                }
    finally:
        server.should_exit = True
        thread.join(timeout=60)
        sock.close()
    print(json.dumps(out, indent=1, sort_keys=True))
    ok = out["ready"].get("status") == "ready" and out.get("first_request", {}).get("status")
    return 0 if ok == 200 else 1


def _wait_ready(client: Any, timeout: float) -> dict[str, Any]:
    """The body of /ready once it is 200, or once loading failed or ``timeout`` passed."""
    import httpx

    deadline = time.monotonic() + timeout
    body: dict[str, Any] = {"status": "loading"}
    while time.monotonic() < deadline:
        try:
            r = client.get("/ready")
            body = r.json()
            if r.status_code == 200 or body.get("status") == "failed":
                return body
        except httpx.HTTPError:  # the server is still starting
            pass
        time.sleep(0.1)
    return body
