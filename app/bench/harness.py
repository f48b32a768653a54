"""What every benchmark shares: the map it runs on, a real server of this checkout on a
loopback port, frames to send, the median of repeated timings (a shared machine's noise
moves it least), and ``--json PATH``: every benchmark's figures, as printed, in one file."""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import httpx
import numpy as np

FRAME_SIZE = (640, 480)


def add_json_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--json", type=Path, default=None, metavar="PATH", help="also write the figures to PATH"
    )


def write_figures(path: Path | None, figures: dict[str, Any]) -> None:
    """The figures as JSON at ``path`` (nothing when None); NaN is written as null."""
    if path is not None:
        path.write_text(json.dumps(_finite(figures), indent=1, default=float) + "\n")


def _finite(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    if isinstance(value, float | np.floating) and not np.isfinite(value):
        return None
    return value


def percentiles_ms(values: list[float]) -> dict[str, float | None]:
    """{"p50", "p95", "p99"} of milliseconds (None each when there are none)."""
    if not values:
        return {"p50": None, "p95": None, "p99": None}
    p = np.percentile(values, [50, 95, 99])
    return {"p50": float(p[0]), "p95": float(p[1]), "p99": float(p[2])}


def median_s(fn: Any, repeat: int) -> float:
    """The median seconds of ``repeat`` calls of ``fn()``."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def load_frames(folder: Path, n: int, keep_size: bool = False) -> list[bytes]:
    """Up to n JPEG frames (640x480, or their own size with ``keep_size``; quality 90) from
    the images of a folder, evenly spread."""
    paths = sorted(p for p in folder.rglob("*") if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
    if not paths:
        raise SystemExit(f"no images found under {folder}; pass --frames DIR")
    picks = [paths[i] for i in np.linspace(0, len(paths) - 1, min(n, len(paths))).astype(int)]
    frames = []
    for p in picks:
        img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if img is None:
            continue
        if not keep_size:
            img = cv2.resize(img, FRAME_SIZE, interpolation=cv2.INTER_AREA)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
        if ok:
            frames.append(buf.tobytes())
    return frames


def bench_map(map_dir: Path | str | None) -> Path:
    """The map a benchmark runs on: ``map_dir``, or the embedded default map (built first if
    it is missing)."""
    if map_dir is not None:
        return Path(map_dir)
    from app.localize.prepare import ensure_default_map

    return Path(ensure_default_map())


def start_server(
    map_dir: Path | None,
    port: int,
    *,
    workers: int | None = None,
    quiet: bool = False,
    env: dict[str, str] | None = None,
) -> subprocess.Popen[bytes]:
    """``python -m app serve`` of this checkout's ``app`` on loopback ``port``.

    The child runs from this checkout's root with it first on ``PYTHONPATH``, so it serves the
    code that started it whichever copy is installed; ``map_dir`` (None: the default map) is
    made absolute for that. ``workers`` sets ``VPR_WORKERS``; ``quiet`` drops its stdout;
    ``env`` adds variables (``VPR_*`` settings) to this process's environment.
    """
    root = str(Path(__file__).resolve().parents[2])
    env = {**os.environ, **(env or {})}
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
    if workers is not None:
        env["VPR_WORKERS"] = str(workers)
    cmd = [sys.executable, "-m", "app", "serve", "--port", str(port), "--log-level", "warning"]
    if map_dir is not None:
        cmd += ["--map", str(Path(map_dir).resolve())]
    out = subprocess.DEVNULL if quiet else None
    return subprocess.Popen(cmd, env=env, cwd=root, stdout=out)


def wait_ready(url: str, proc: subprocess.Popen[bytes] | None, timeout: float = 600.0) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        if proc is not None and proc.poll() is not None:
            raise SystemExit(f"server exited with code {proc.returncode}")
        try:
            if httpx.get(f"{url}/ready", timeout=2.0).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.3)
    raise SystemExit(f"server at {url} not ready after {timeout:.0f} s")
