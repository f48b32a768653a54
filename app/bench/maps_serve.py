"""`python -m app bench maps-serve`: two maps served by one process; map A's latency idle
and while map B rebuilds.

Starts a real server (``python -m app serve``) on a free loopback port with VPR_MAPS serving
``a`` (``--map``, or the embedded default map; served read-only, nothing of it is written)
and ``b`` (a temporary copy of ``--map-b``, default the same map: its rebuild writes it).
Each of ``--rounds`` rounds sends ``--requests`` frames one after another to
``POST /localize?map=a`` with nothing else running (idle), then starts
``POST /admin/index/rebuild?map=b`` and sends frames to ``a`` again until the rebuild ends
(starting another rebuild when one ends before ``--requests`` frames were answered). Only
requests sent while a rebuild was running count as "during". Rounds alternate so that both
figures see the same drift of a shared machine; the machine's load average during each phase
is printed beside them (other work on the machine moves a p50 more than a rebuild does).
Prints both p50s and their ratio (the target: at most 1.3). ``--external`` adds a phase
with b rebuilt by another process: what the shared cores alone cost, beside the rebuild
inside the server (which would also show a lock or the interpreter's lock held).
"""

from __future__ import annotations

import argparse
import os
import secrets
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from app.bench.harness import (
    add_json_argument,
    bench_map,
    free_port,
    load_frames,
    percentiles_ms,
    start_server,
    wait_ready,
    write_figures,
)

TARGET_RATIO = 1.3  # issue 21: map A's p50 during B's rebuild within 1.3x of its idle p50


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--map", default=None, help="map A (default: the embedded default map)")
    parser.add_argument("--map-b", default=None, help="map B, copied and rebuilt (default: A)")
    parser.add_argument("--frames", type=Path, default=None,
                        help="folder of query photos (default: map A's images)")  # fmt: skip
    parser.add_argument("--n-frames", type=int, default=8, help="distinct frames sent")
    parser.add_argument("--requests", type=int, default=30,
                        help="requests to map A per phase of each round")  # fmt: skip
    parser.add_argument("--rounds", type=int, default=2, help="idle / rebuild rounds")
    parser.add_argument("--max-rebuilds", type=int, default=3,
                        help="rebuilds of B per round at most")  # fmt: skip
    parser.add_argument("--external", action="store_true",
                        help="also time map A while B is rebuilt by another process "
                        "(`map rebuild`, at the nice of the server's rebuild): the cores "
                        "shared, nothing else of the server")  # fmt: skip
    parser.add_argument("--keep-size", action="store_true",
                        help="send the frames at their own size (default 640x480)")  # fmt: skip
    add_json_argument(parser)


class Client:
    """Frames to map ``a``, admin calls to map ``b``, of one server."""

    def __init__(self, url: str, token: str, frames: list[bytes]) -> None:
        self.http = httpx.Client(base_url=url, timeout=120.0)
        self.admin = {"Authorization": f"Bearer {token}"}
        self.frames = frames
        self.sent = 0
        self.errors = 0
        self.load: list[float] = []  # the machine's 1-minute load average at each request
        self.answers: dict[int, Any] = {}  # frame -> its first answer (best match, position)
        self.changed = 0  # answers that differ from that frame's first one

    def localize_a(self) -> float | None:
        """Milliseconds of one frame on map a (None: it failed)."""
        index = self.sent % len(self.frames)
        frame = self.frames[index]
        self.sent += 1
        self.load.append(os.getloadavg()[0])
        t0 = time.perf_counter()
        r = self.http.post("/localize", params={"map": "a"}, content=frame,
                           headers={"content-type": "image/jpeg"})  # fmt: skip
        ms = (time.perf_counter() - t0) * 1e3
        if r.status_code != 200:
            self.errors += 1
            return None
        body = r.json()
        answer = ([m["image_id"] for m in body["matches"]], body["estimate"])
        self.changed += self.answers.setdefault(index, answer) != answer
        return ms

    def rebuild_b(self) -> str:
        r = self.http.post("/admin/index/rebuild", params={"map": "b"}, headers=self.admin)
        if r.status_code != 202:
            raise SystemExit(f"rebuild of map b refused: {r.status_code} {r.text}")
        return str(r.json()["job_id"])

    def job(self, job_id: str) -> dict[str, Any]:
        body: dict[str, Any] = self.http.get(f"/admin/jobs/{job_id}", headers=self.admin).json()
        return body

    def maps(self) -> dict[str, dict[str, Any]]:
        return {m["name"]: m for m in self.http.get("/maps").json()["maps"]}


def idle_phase(client: Client, n: int) -> list[float]:
    return [ms for ms in (client.localize_a() for _ in range(n)) if ms is not None]


def rebuild_phase(client: Client, n: int, max_rebuilds: int) -> tuple[list[float], list[float]]:
    """(latencies ms of frames sent while b rebuilt, seconds of each rebuild)."""
    during: list[float] = []
    rebuilds: list[float] = []
    while len(during) < n and len(rebuilds) < max_rebuilds:
        job_id, t0 = client.rebuild_b(), time.perf_counter()
        while True:
            job = client.job(job_id)
            if job["finished"] is not None:
                break
            ms = client.localize_a()
            if ms is not None and client.job(job_id)["finished"] is None:
                during.append(ms)  # the rebuild ran from before this frame to after it
        if job["state"] != "succeeded":
            raise SystemExit(f"rebuild of map b failed: {job['error']}")
        rebuilds.append(time.perf_counter() - t0)
    return during, rebuilds


def external_phase(client: Client, map_b: Path, n: int, max_rebuilds: int
                   ) -> tuple[list[float], list[float]]:  # fmt: skip
    """As ``rebuild_phase``, with b rebuilt by ``python -m app map rebuild`` in a process of
    its own at the server's rebuild nice (the server then loads the generation it wrote)."""
    from app.api.workers import HEAVY_NICE

    root = Path(__file__).resolve().parents[2]
    during: list[float] = []
    rebuilds: list[float] = []
    while len(during) < n and len(rebuilds) < max_rebuilds:
        t0 = time.perf_counter()
        proc = subprocess.Popen(
            [sys.executable, "-m", "app", "map", "rebuild", str(map_b), "--quiet"],
            cwd=root, stdout=subprocess.DEVNULL, preexec_fn=lambda: os.nice(HEAVY_NICE),
        )  # fmt: skip
        while proc.poll() is None:
            ms = client.localize_a()
            if ms is not None and proc.poll() is None:
                during.append(ms)
        if proc.returncode != 0:
            raise SystemExit(f"`map rebuild {map_b}` exited {proc.returncode}")
        rebuilds.append(time.perf_counter() - t0)
    return during, rebuilds


def main(args: argparse.Namespace) -> int:
    map_a = bench_map(args.map).resolve()
    frames = load_frames(args.frames or map_a / "images", args.n_frames, args.keep_size)
    token = secrets.token_hex(16)
    work = Path(tempfile.mkdtemp(prefix="vpr-maps-serve-"))
    map_b = work / "b"
    shutil.copytree(Path(args.map_b or map_a), map_b)
    env = {
        "VPR_MAPS": f"a={map_a},b={map_b}",
        "VPR_MAPS_READ_ONLY": "a",
        "VPR_ADMIN_TOKEN": token,
        "VPR_JOBS_DIR": str(work / "jobs"),
    }
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    proc = start_server(None, port, quiet=True, env=env)
    idle: list[float] = []
    during: list[float] = []
    rebuilds: list[float] = []
    external: list[float] = []
    external_s: list[float] = []
    try:
        wait_ready(url, proc)
        client = Client(url, token, frames)
        idle_phase(client, min(4, len(frames)))  # warm-up
        before = client.maps()
        load: dict[str, list[float]] = {"idle": [], "during": [], "external": []}
        for _ in range(max(1, args.rounds)):
            start = len(client.load)
            idle += idle_phase(client, args.requests)
            load["idle"] += client.load[start:]
            start = len(client.load)
            got, took = rebuild_phase(client, args.requests, args.max_rebuilds)
            during, rebuilds = during + got, rebuilds + took
            load["during"] += client.load[start:]
            if args.external:
                start = len(client.load)
                got, took = external_phase(client, map_b, args.requests, args.max_rebuilds)
                external, external_s = external + got, external_s + took
                load["external"] += client.load[start:]
        after = client.maps()
    finally:
        proc.terminate()
        proc.wait(timeout=30)
        shutil.rmtree(work, ignore_errors=True)
    p_idle, p_during = percentiles_ms(idle), percentiles_ms(during)
    ratio = (
        p_during["p50"] / p_idle["p50"] if p_idle["p50"] and p_during["p50"] is not None else None
    )
    fig = {
        "map_a": str(map_a),
        "references_a": after["a"]["references"],
        "references_b": after["b"]["references"],
        "frames": len(frames),
        "frame_size": "own-size" if args.keep_size else "640x480",
        "rounds": max(1, args.rounds),
        "idle_ms": p_idle | {"n": len(idle)},
        "during_rebuild_ms": p_during | {"n": len(during)},
        "ratio_p50": ratio,
        "target_ratio": TARGET_RATIO,
        "rebuilds": len(rebuilds),
        "rebuild_s": rebuilds,
        "generation_b": {"before": before["b"]["generation"], "after": after["b"]["generation"]},
        "generation_a": {"before": before["a"]["generation"], "after": after["a"]["generation"]},
        "during_external_rebuild_ms": (
            percentiles_ms(external) | {"n": len(external), "rebuild_s": external_s}
            if args.external
            else None
        ),
        "load_1min": {k: float(np.mean(v)) if v else None for k, v in load.items()},
        "answers_changed": client.changed,
        "errors": client.errors,
    }
    _print(fig)
    write_figures(args.json, fig)
    return 0 if client.errors == 0 and client.changed == 0 else 1


def _print(fig: dict[str, Any]) -> None:
    nan = float("nan")
    idle, during = fig["idle_ms"], fig["during_rebuild_ms"]
    print(f"map a {fig['map_a']} ({fig['references_a']} references), map b its copy "
          f"({fig['references_b']}); {fig['frames']} frames x {fig['frame_size']} JPEG, "
          f"one at a time, {fig['rounds']} rounds")  # fmt: skip
    print(f"map a idle            p50 {idle['p50'] or nan:7.1f} ms  p95 "
          f"{idle['p95'] or nan:7.1f} ms  ({idle['n']} requests)")  # fmt: skip
    print(f"map a, b rebuilding   p50 {during['p50'] or nan:7.1f} ms  p95 "
          f"{during['p95'] or nan:7.1f} ms  ({during['n']} requests, {fig['rebuilds']} "
          f"rebuilds of b, {sum(fig['rebuild_s']):.1f} s)")  # fmt: skip
    ext = fig["during_external_rebuild_ms"]
    if ext is not None:
        ratio = (ext["p50"] or nan) / (idle["p50"] or nan)
        print(f"map a, b rebuilt by another process  p50 {ext['p50'] or nan:7.1f} ms  "
              f"({ext['n']} requests, {sum(ext['rebuild_s']):.1f} s): ratio "
              f"{ratio:.2f}")  # fmt: skip
    load = fig["load_1min"]
    print("machine load (1 min, mean): " + ", ".join(
        f"{k} {v:.1f}" for k, v in load.items() if v is not None))  # fmt: skip
    print(f"ratio p50 during / idle = {fig['ratio_p50'] or nan:.2f} (target <= "
          f"{fig['target_ratio']}); answers of a changed {fig['answers_changed']}, errors "
          f"{fig['errors']}")  # fmt: skip
