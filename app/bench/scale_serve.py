"""What ``bench scale`` measures of a served map: the time to ``/ready`` from a cold page cache,
the server's memory, and answers over HTTP sent alternately to it and to the walk's own map,
served side by side."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from app.bench.harness import free_port, start_server, wait_ready


def drop_page_cache(folder: Path) -> int:
    """Ask the kernel to forget the cached pages of every file under ``folder`` (written and
    synced, so clean: ``POSIX_FADV_DONTNEED`` drops them); returns the bytes of those files."""
    total = 0
    for p in Path(folder).rglob("*"):
        if not p.is_file():
            continue
        total += p.stat().st_size
        fd = os.open(p, os.O_RDONLY)
        try:
            os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
        finally:
            os.close(fd)
    return total


def process_memory(pid: int) -> dict[str, float]:
    """{"rss_mb", "peak_rss_mb"} of a process (VmRSS, VmHWM of /proc/PID/status)."""
    out = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            out["rss_mb" if key == "VmRSS" else "peak_rss_mb"] = int(value.split()[0]) / 1024
    return out


def _answer(client: httpx.Client, frame: bytes) -> tuple[float, dict[str, Any]]:
    t0 = time.perf_counter()
    r = client.post("/localize", params={"k": 1}, content=frame,
                    headers={"Content-Type": "image/jpeg"})  # fmt: skip
    ms = (time.perf_counter() - t0) * 1e3
    r.raise_for_status()
    return ms, r.json()


def serve_side_by_side(
    maps: dict[str, Path], frames: list[bytes], truth: np.ndarray, tolerance: float
) -> dict[str, dict[str, Any]]:
    """Per map name: seconds to ``/ready`` from a cold page cache, the first answer's ms, p50
    of every answer (the frames sent to each server in turn, so that the shared machine's
    noise falls on both alike), R@1 (top match within ``tolerance`` of the truth x),
    precision and share of ``localized: true``, and the server's memory after."""
    procs, urls, ready = {}, {}, {}
    try:
        for name, path in maps.items():
            drop_page_cache(path)
            port = free_port()
            urls[name] = f"http://127.0.0.1:{port}"
            t0 = time.perf_counter()
            procs[name] = start_server(path, port, workers=1, quiet=True)
            wait_ready(urls[name], procs[name], timeout=1800)
            ready[name] = time.perf_counter() - t0
        clients = {n: httpx.Client(base_url=u, timeout=600.0) for n, u in urls.items()}
        ms: dict[str, list[float]] = {n: [] for n in maps}
        top: dict[str, list[float]] = {n: [] for n in maps}
        loc: dict[str, list[bool]] = {n: [] for n in maps}
        for i, frame in enumerate(frames):
            names = list(maps) if i % 2 == 0 else list(maps)[::-1]
            for name in names:
                t, body = _answer(clients[name], frame)
                ms[name].append(t)
                matches = body.get("matches") or []
                x = matches[0]["position"]["x"] if matches else np.inf
                top[name].append(abs(float(x) - float(truth[i])))
                loc[name].append(bool(body.get("localized")))
        out = {}
        for name in maps:
            right = np.array(top[name]) <= tolerance
            localized = np.array(loc[name])
            out[name] = {
                "ready_s": round(ready[name], 1),
                "first_ms": round(ms[name][0], 1),
                "http_p50_ms": round(float(np.median(ms[name][1:] or ms[name])), 1),
                "recall_at_1": round(float(right.mean()), 3),
                "localized": round(float(localized.mean()), 3),
                "precision": round(float((right & localized).sum() / max(localized.sum(), 1)), 3),
                **{k: round(v, 1) for k, v in process_memory(procs[name].pid).items()},
            }
        for c in clients.values():
            c.close()
        return out
    finally:
        for p in procs.values():
            p.terminate()
            p.wait(timeout=60)
