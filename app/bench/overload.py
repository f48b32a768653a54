"""`python -m app bench overload`: N clients sending big photos, and a robot beside them.

Starts a real server (``python -m app serve``) in a subprocess on a free loopback port, then
1. the robot alone: 640x480 JPEG frames at ``--robot-hz`` (it waits for each answer, and
   sends the next frame at the next tick): its unloaded latency;
2. the same robot beside ``--clients`` clients that each send ``--megapixels`` photos (a map
   photo enlarged, with sensor-like grain so the JPEG is as large as a camera's) in a loop;
   ``--shape tall`` and ``strip`` send the shapes that cost most memory (``shaped``).
   By default a client waits the Retry-After it is given after a 503; ``--no-backoff``
   makes them retry at once, as a hostile client would.
The two phases alternate ``--rounds`` times (``--baseline`` and ``--duration`` seconds in
all), so that the ratio compares figures taken on the same shared machine.

Prints the server process's peak RSS (the kernel's high-water mark, and the largest RSS
sampled during the loaded phase), status counts per client kind (503s with and without
Retry-After), latency percentiles of the answers, and the robot's p50 loaded / unloaded,
both measured in this run. Exit code 1 when an answer was neither 200 nor 503 with
Retry-After, or a request failed at the connection.
"""

from __future__ import annotations

import argparse
import collections
import math
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import httpx
import numpy as np

from app.bench.harness import (
    add_json_argument,
    bench_map,
    free_port,
    percentiles_ms,
    start_server,
    wait_ready,
    write_figures,
)

ROBOT_SIZE = (640, 480)


@dataclass
class Tally:
    """Answers of one kind of client: status counts and latencies (ms) of the 200s."""

    statuses: collections.Counter[str] = field(default_factory=collections.Counter)
    ok_ms: list[float] = field(default_factory=list)
    localized: int = 0
    lock: threading.Lock = field(default_factory=threading.Lock)

    def record(self, status: str, ms: float, localized: bool = False) -> None:
        with self.lock:
            self.statuses[status] += 1
            if status == "200":
                self.ok_ms.append(ms)
                self.localized += localized

    def percentiles(self) -> str:
        if not self.ok_ms:
            return "no 200 answers"
        p = np.percentile(self.ok_ms, [50, 95, 99])
        return f"p50 {p[0]:.0f}  p95 {p[1]:.0f}  p99 {p[2]:.0f} ms ({len(self.ok_ms)} answers)"

    def figures(self) -> dict:
        """{"statuses": {status: count}, "answers", "ok_ms": percentiles, "localized"}."""
        return {
            "statuses": dict(sorted(self.statuses.items())),
            "answers": sum(self.statuses.values()),
            "ok_ms": percentiles_ms(self.ok_ms),
            "localized": self.localized,
        }


SHAPES = ("photo", "tall", "strip")


def shaped(img: np.ndarray, shape: str, megapixels: float, rng: np.random.Generator) -> bytes:
    """One client's photo of ``shape`` from a map photo (BGR): ``photo`` a 4:3 camera JPEG of
    ``megapixels`` with sensor-like grain; ``tall`` a PNG of that many pixels 2.5 times as
    high as wide (the most a photo is described at, and decoded whole); ``strip`` a PNG one
    pixel wide and 128-200 high (a few hundred bytes that were enlarged to the working
    width: 640x81920 before SURF)."""
    if shape == "strip":
        column = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)[:, [img.shape[1] // 2]]
        strip = cv2.resize(column, (1, int(rng.integers(128, 201))), interpolation=cv2.INTER_AREA)
        return cv2.imencode(".png", strip)[1].tobytes()
    aspect = 4 / 3 if shape == "photo" else 1 / 2.5
    width = int(math.sqrt(megapixels * 1e6 * aspect))
    height = int(megapixels * 1e6 // width)
    large = cv2.resize(img, (width, height), interpolation=cv2.INTER_CUBIC)
    if shape == "tall":
        return cv2.imencode(".png", large, [cv2.IMWRITE_PNG_COMPRESSION, 1])[1].tobytes()
    # grain of sigma 6 at quality 92: ~7.5 MiB at 25 MP, as a phone camera writes
    noise = rng.normal(0, 6, large.shape[:2]).astype(np.float32)[..., None]
    large = np.clip(large + noise, 0, 255).astype(np.uint8)
    return cv2.imencode(".jpg", large, [cv2.IMWRITE_JPEG_QUALITY, 92])[1].tobytes()


def photos(
    map_dir: Path, megapixels: float, n: int, seed: int = 0, shape: str = "photo"
) -> tuple[list[bytes], list]:
    """(``n`` big photos of ``shape`` (``shaped``), 640x480 robot JPEGs) made from the map's
    own photos."""
    files = sorted((map_dir / "images").glob("*"))
    if not files:
        raise SystemExit(f"{map_dir}/images has no photos to send")
    picks = [files[i] for i in np.linspace(0, len(files) - 1, max(n, 20)).astype(int)]
    rng = np.random.default_rng(seed)
    big, robot = [], []
    for i, path in enumerate(picks):
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            continue
        small = cv2.resize(img, ROBOT_SIZE, interpolation=cv2.INTER_AREA)
        robot.append(cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes())
        if i < n:
            big.append(shaped(img, shape, megapixels, rng))
    return big, robot


def post(client: httpx.Client, data: bytes) -> tuple[str, float, float | None, bool]:
    """(status or error name, ms, Retry-After seconds or None, localized)."""
    t0 = time.perf_counter()
    ctype = "image/png" if data[:4] == b"\x89PNG" else "image/jpeg"
    try:
        r = client.post("/localize", content=data, headers={"content-type": ctype})
    except httpx.HTTPError as exc:
        return type(exc).__name__, (time.perf_counter() - t0) * 1e3, None, False
    ms = (time.perf_counter() - t0) * 1e3
    retry = r.headers.get("retry-after")
    status = str(r.status_code)
    if r.status_code == 503 and retry is None:
        status = "503 without Retry-After"
    localized = r.status_code == 200 and bool(r.json().get("localized"))
    return status, ms, float(retry) if retry else None, localized


def robot(url: str, frames: list[bytes], hz: float, stop: threading.Event, tally: Tally) -> None:
    period = 1.0 / hz
    with httpx.Client(base_url=url, timeout=60.0) as client:
        i, next_at = 0, time.perf_counter()
        while not stop.is_set():
            status, ms, _, localized = post(client, frames[i % len(frames)])
            tally.record(status, ms, localized)
            i += 1
            next_at += period
            now = time.perf_counter()
            if next_at < now:  # late: the next frame goes at the next tick from now
                next_at = now + period - (now - next_at) % period
            time.sleep(max(0.0, next_at - now))


def heavy(url: str, photo: bytes, stop: threading.Event, tally: Tally, backoff: bool) -> None:
    with httpx.Client(base_url=url, timeout=120.0) as client:
        while not stop.is_set():
            status, ms, retry, localized = post(client, photo)
            tally.record(status, ms, localized)
            if retry is not None and backoff:
                stop.wait(retry)
            elif status not in ("200", "503"):
                stop.wait(0.2)  # a connection error: do not spin


def phase(
    url: str,
    frames: list[bytes],
    big: list[bytes],
    args: argparse.Namespace,
    seconds: float,
    robot_tally: Tally,
    heavy_tally: Tally | None,
) -> None:
    """The robot for ``seconds``, beside ``args.clients`` clients of big photos unless
    ``heavy_tally`` is None."""
    stop = threading.Event()
    threads = [threading.Thread(target=robot, args=(url, frames, args.robot_hz, stop, robot_tally))]
    if heavy_tally is not None:
        threads += [
            threading.Thread(
                target=heavy,
                args=(url, big[i % len(big)], stop, heavy_tally, not args.no_backoff),
            )
            for i in range(args.clients)
        ]
    for th in threads:
        th.start()
    time.sleep(seconds)
    stop.set()
    for th in threads:
        th.join()


class RssSampler:
    """Largest resident set size of a process, sampled every ``period`` seconds."""

    def __init__(self, pid: int, period: float = 0.05) -> None:
        self.pid, self.period, self.max_kb = pid, period, 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def status_kb(self, key: str) -> int:
        try:
            for line in Path(f"/proc/{self.pid}/status").read_text().splitlines():
                if line.startswith(key + ":"):
                    return int(line.split()[1])
        except OSError:
            pass
        return 0

    def _run(self) -> None:
        while not self._stop.is_set():
            self.max_kb = max(self.max_kb, self.status_kb("VmRSS"))
            self._stop.wait(self.period)

    def __enter__(self) -> RssSampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--map", type=Path, default=None, help="map dir (default: default map)")
    parser.add_argument("--clients", type=int, default=16, help="clients sending big photos")
    parser.add_argument("--megapixels", type=float, default=25.0, help="size of their photos")
    parser.add_argument(
        "--shape",
        choices=SHAPES,
        default="photo",
        help="their photos: photo (4:3 JPEG), tall (PNG 2.5x as high as wide), strip (1 px "
        "wide PNG, 128-200 high; --megapixels unused)",
    )
    parser.add_argument("--duration", type=float, default=30.0, help="loaded phase, seconds")
    parser.add_argument("--baseline", type=float, default=10.0, help="robot alone, seconds")
    parser.add_argument("--robot-hz", type=float, default=10.0, help="robot frame rate")
    parser.add_argument(
        "--no-backoff", action="store_true", help="clients retry at once after a 503"
    )
    parser.add_argument(
        "--rounds", type=int, default=3, help="alternations of the robot alone and loaded"
    )
    parser.add_argument(
        "--warmup", type=float, default=2.0, help="robot alone before timing, seconds"
    )
    add_json_argument(parser)


def main(args: argparse.Namespace) -> int:
    map_dir = bench_map(args.map)
    big, frames = photos(Path(map_dir), args.megapixels, min(args.clients, 8), shape=args.shape)
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    proc = start_server(Path(map_dir), port)
    try:
        wait_ready(url, proc)
        sampler = RssSampler(proc.pid)
        alone, beside, loaded = Tally(), Tally(), Tally()
        phase(url, frames, big, args, args.warmup, Tally(), None)  # connection, first frames
        rounds = max(1, args.rounds)
        with sampler:
            for _ in range(rounds):  # alternate, so that both phases see the same machine
                phase(url, frames, big, args, args.baseline / rounds, alone, None)
                phase(url, frames, big, args, args.duration / rounds, beside, loaded)
        hwm_kb = sampler.status_kb("VmHWM")
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    mb = [len(b) / 2**20 for b in big]
    env = "  ".join(
        f"VPR_{k}={os.environ.get(f'VPR_{k}', 'default')}"
        for k in ("MAX_INFLIGHT", "MAX_QUEUE", "MAX_SIDE")
    )
    print(f"map {map_dir}  {env}")
    kind = {"photo": f"{args.megapixels:g} MP JPEG", "tall": f"{args.megapixels:g} MP tall PNG",
            "strip": "1-px-wide PNG strips"}[args.shape]  # fmt: skip
    print(
        f"{args.clients} clients x {kind} ({min(mb):.2g}-{max(mb):.2g} MiB), "
        f"{'no backoff' if args.no_backoff else 'waiting Retry-After'}, {args.duration:g} s "
        f"beside the robot ({args.baseline:g} s alone) in {args.rounds} rounds; "
        f"robot {ROBOT_SIZE[0]}x{ROBOT_SIZE[1]} at {args.robot_hz:g} Hz"
    )
    print(f"server peak RSS: {hwm_kb / 1024:.0f} MB (VmHWM), "
          f"{sampler.max_kb / 1024:.0f} MB (largest sample during the run)")  # fmt: skip
    for label, tally in (("robot alone", alone), ("robot loaded", beside), ("big photos", loaded)):
        counts = ", ".join(f"{k}: {v}" for k, v in sorted(tally.statuses.items()))
        print(f"{label:13s} {counts}")
        print(f"{'':13s} {tally.percentiles()}; localized {tally.localized}")
    ratio = None
    if alone.ok_ms and beside.ok_ms:
        a, b = float(np.median(alone.ok_ms)), float(np.median(beside.ok_ms))
        ratio = b / a
        print(f"robot p50 loaded / alone = {b:.0f} / {a:.0f} ms = {ratio:.2f}x")
    allowed = {"200", "503"}
    bad = sorted({k for t in (alone, beside, loaded) for k in t.statuses if k not in allowed})
    if bad:
        print(f"answers other than 200 or 503 with Retry-After: {bad}")
    write_figures(
        args.json,
        {
            "clients": args.clients,
            "megapixels": args.megapixels,
            "photo_mib": [min(mb), max(mb)],
            "backoff": not args.no_backoff,
            "peak_rss_mb": hwm_kb / 1024,
            "max_sampled_rss_mb": sampler.max_kb / 1024,
            "robot_alone": alone.figures(),
            "robot_loaded": beside.figures(),
            "big_photos": loaded.figures(),
            "robot_p50_loaded_over_alone": ratio,
            "unexpected": bad,
        },
    )
    return 1 if bad else 0
