"""`python -m app bench pose`: what the pose adds to POST /localize, measured side by side.

Starts a real server (``python -m app serve``) on a free loopback port unless ``--url`` is
given, and sends every query photo (at its own size, JPEG) of a folder with ``poses.csv``
(full cameras: the photo's fx, fy, cx, cy are sent) twice per round, one request after the
other: once with ``pose=false`` (the paper's pipeline alone) and once with the pose, which
one first alternating by round. The
machine is shared, so the two are interleaved photo by photo and the figure that matters is
the difference of their medians, and the median of the paired differences. With a server it
started, the server process's CPU time per request is reported too (from /proc, 10 ms ticks
summed over all requests of a kind), which the load of other processes does not inflate.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Mapping
from pathlib import Path

import cv2
import httpx
import numpy as np

from app.bench.harness import add_json_argument, free_port, start_server, wait_ready, write_figures


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a process so far (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def load_queries(folder: Path, quality: int) -> list[tuple[str, bytes, dict[str, float]]]:
    """(name, JPEG bytes, {fx, fy, cx, cy}) of every photo of a csv source with intrinsics."""
    from app.maps.importers import load_source

    out = []
    for im in load_source(folder, "csv").images:
        if im.intrinsics is None:
            raise SystemExit(f"{im.name}: poses.csv gives no fx,fy,cx,cy")
        img = cv2.imread(str(im.path), cv2.IMREAD_COLOR)
        if img is None:
            raise SystemExit(f"{im.path}: cannot be read as an image")
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
        if not ok:
            raise SystemExit(f"{im.name}: cannot be encoded as JPEG")
        k = dict(zip(("fx", "fy", "cx", "cy"), (float(v) for v in im.intrinsics), strict=True))
        out.append((im.name, buf.tobytes(), k))
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--map", type=Path, required=True, help="map directory to serve")
    parser.add_argument("--queries", type=Path, required=True, help="photos + poses.csv")
    parser.add_argument("--url", default=None, help="use a running server instead")
    parser.add_argument("--rounds", type=int, default=5, help="passes over the photos")
    parser.add_argument("--quality", type=int, default=90, help="JPEG quality of the uploads")
    add_json_argument(parser)


def main(args: argparse.Namespace) -> int:
    queries = load_queries(args.queries, args.quality)
    proc = None
    url = args.url
    if url is None:
        port = free_port()
        url = f"http://127.0.0.1:{port}"
        proc = start_server(args.map, port)
    ms: dict[str, list[float]] = {"off": [], "on": []}
    cpu = {"off": 0.0, "on": 0.0}
    served: dict[str, list[list[float]]] = {"off": [], "on": []}
    posed = 0
    try:
        wait_ready(url, proc)
        with httpx.Client(base_url=url, timeout=120.0) as client:

            def send(data: bytes, params: Mapping[str, str | float], kind: str) -> dict:
                c0 = cpu_seconds(proc.pid) if proc is not None else 0.0
                t0 = time.perf_counter()
                r = client.post("/localize", content=data, params=params,
                                headers={"content-type": "image/jpeg"})  # fmt: skip
                ms[kind].append((time.perf_counter() - t0) * 1e3)
                if proc is not None:
                    cpu[kind] += cpu_seconds(proc.pid) - c0
                r.raise_for_status()
                body: dict = r.json()
                t = body["timing_ms"]
                served[kind].append([t["features"], t["search"], t.get("pose", 0.0)])
                return body

            for _, data, k in queries[:2]:  # warm-up: numba kernels, index pages
                send(data, {"pose": "false"}, "off")
                send(data, k, "on")
            for kind in ms:
                ms[kind].clear()
                served[kind].clear()
                cpu[kind] = 0.0
            for r in range(max(1, args.rounds)):
                for _, data, k in queries:  # which goes first alternates by round
                    if r % 2:
                        posed += send(data, k, "on")["pose"] is not None
                    send(data, {"pose": "false"}, "off")
                    if not r % 2:
                        posed += send(data, k, "on")["pose"] is not None
    finally:
        if proc is not None:
            proc.terminate()
            proc.wait(timeout=30)
    n = len(ms["on"])
    paired = np.array(ms["on"]) - np.array(ms["off"])
    h, w = cv2.imdecode(np.frombuffer(queries[0][1], np.uint8), cv2.IMREAD_GRAYSCALE).shape[:2]  # type: ignore[union-attr]
    out = {
        "photos": len(queries),
        "size": f"{w}x{h}",
        "requests_per_kind": n,
        "poses": posed,
        "p50_ms_without_pose": float(np.median(ms["off"])),
        "p50_ms_with_pose": float(np.median(ms["on"])),
        "p50_added_ms": float(np.median(ms["on"]) - np.median(ms["off"])),
        "paired_added_ms_median": float(np.median(paired)),
        "server_ms_medians": {
            kind: dict(
                zip(
                    ("features", "search", "pose"),
                    np.median(np.array(v), axis=0).round(2).tolist(),
                    strict=True,
                )
            )
            for kind, v in served.items()
        },  # fmt: skip
    }
    if proc is not None:
        out["server_cpu_ms_per_request"] = {k: round(1e3 * v / n, 1) for k, v in cpu.items()}
        out["server_cpu_added_ms"] = round(1e3 * (cpu["on"] - cpu["off"]) / n, 1)
    print(json.dumps(out, indent=1))
    write_figures(args.json, out)
    return 0
