"""Ready means fast: the start-up warm-up, and ``python -m app warm`` that fills the caches.

``warm_up(map)`` is what the server runs before ``/ready`` turns 200: every SURF kernel is
made ready (loaded from numba's on-disk cache, or compiled when the cache is cold) and one of
the map's own photos is localized as a request would be, which also touches the FAISS index.

``python -m app warm [--map MAPDIR]`` does, at install or image build time, what a first
start and its first request do: it builds the default map when no map is given (as ``serve``
would), starts the service in this process on a loopback port exactly as ``serve`` does,
waits for ``/ready`` and sends a map photo through ``POST /localize``. The kernels are then in
the on-disk cache and every module a start and a request import has its bytecode (unless
PYTHONDONTWRITEBYTECODE is set), so no user's request pays for them. It prints a JSON summary
and exits 1 when the map cannot be served.
"""

from __future__ import annotations

import argparse
import json
import logging
import socket
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from app.errors import MapError
from app.maps.model import ReferenceMap

log = logging.getLogger("app.api")

WARM_UP_PHOTOS = 3  # map photos tried, in map order, before a synthetic picture


def warm_up(ref_map: ReferenceMap, max_side: int | None = None) -> dict[str, Any]:
    """Make every SURF kernel ready, then localize one of the map's own photos against it, as
    a request would (decoded from its file at working size), so that a map that loads but
    cannot answer, or answers slowly at first, is never served.

    Falls back to a seeded synthetic picture when no photo file of the map can be read (the
    pipeline still runs end to end). Returns {"photo", "localized", "ms", "kernels_ms",
    "kernels": ``app.features.kernel_stats()``}; raises MapError naming the map and the
    photo when the localize fails.
    """
    from app.api.uploads import decode_image
    from app.features import kernel_stats
    from app.features import warm_up as warm_kernels
    from app.localize import localize

    kernels_s = warm_kernels()
    gray, photo = None, "(synthetic picture)"
    for image_id in np.asarray(ref_map.image_ids)[:WARM_UP_PHOTOS]:
        rec = ref_map.image(int(image_id))
        path = Path(ref_map.path) / "images" / rec.name
        try:
            gray = decode_image(path.read_bytes(), 1 << 62, max_side)
        except (OSError, ValueError) as exc:
            log.warning("warm-up: map photo %s unreadable (%s)", path, exc)
            continue
        photo = rec.name
        break
    if gray is None:
        rng = np.random.default_rng(0)
        gray = (rng.random((480, 640)) * 255).astype(np.uint8)
    t0 = time.perf_counter()
    try:
        result = localize(ref_map, gray, k=1)
    except Exception as exc:
        raise MapError(
            f"{ref_map.path}: the map loaded but localizing its photo {photo} failed: {exc}"
        ) from exc
    ms = (time.perf_counter() - t0) * 1e3
    if not result.localized and photo != "(synthetic picture)":
        log.warning("warm-up: map photo %s did not localize on its own map (%s)", photo,
                    result.reason)  # fmt: skip
    kernels = kernel_stats()
    if kernels["compiled"]:
        log.warning("warm-up: %d SURF kernels were compiled (%.1f s): the kernel cache was cold "
                    "or made on another CPU; `python -m app warm` fills it at install time",
                    kernels["compiled"], kernels_s)  # fmt: skip
    return {
        "photo": photo,
        "localized": bool(result.localized),
        "ms": round(ms, 1),
        "kernels_ms": round(kernels_s * 1e3, 1),
        "kernels": kernels,
    }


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
