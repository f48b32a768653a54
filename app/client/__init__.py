"""Clients of a running server: `client localize IMAGE` and `client replay DIR --hz 10`.

``replay`` plays a folder of frames the way a robot would: one HTTP connection kept alive,
frames sent at a fixed rate (a frame that takes longer than the period delays the next one;
none are skipped), one line per pose, then latency percentiles and the share localized.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from app.client.image_types import READ, SNIFF_BYTES, SUFFIXES, image_type

DEFAULT_URL = "http://127.0.0.1:8000"
IMAGE_SUFFIXES = SUFFIXES  # the frames ``replay`` plays


def content_type(path: Path, data: bytes | None = None) -> str:
    """The content type a photo is sent with: what its bytes show (``image_type``), else
    application/octet-stream (which the server refuses, saying what it accepts)."""
    head = data if data is not None else _head(path)
    return image_type(head, path.name) or "application/octet-stream"


def _head(path: Path) -> bytes:
    with open(path, "rb") as f:
        return f.read(SNIFF_BYTES)


def post_frame(
    client: httpx.Client,
    path: Path,
    k: int = 4,
    backend: str = "surf",
    session: str | None = None,
    map_name: str | None = None,
) -> tuple[int, dict[str, Any]]:
    """(status, JSON answer) of one frame sent as a raw image/* body, in ``session`` if set,
    on the map named ``map_name`` if set (a server of several maps)."""
    params: dict[str, Any] = {"k": k, "backend": backend}
    if session is not None:
        params["session"] = session
    if map_name is not None:
        params["map"] = map_name
    data = path.read_bytes()
    resp = client.post(
        "/localize",
        params=params,
        content=data,
        headers={"content-type": content_type(path, data)},
    )
    try:
        body = resp.json()
    except ValueError:
        body = {"detail": resp.text}
    return resp.status_code, body


def percentiles(ms: list[float]) -> dict[str, float]:
    if not ms:
        return {"p50": float("nan"), "p95": float("nan"), "p99": float("nan")}
    a = np.asarray(ms, dtype=np.float64)
    return {f"p{q}": float(np.percentile(a, q)) for q in (50, 95, 99)}


def add_localize_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "image", type=Path, help=f"photo to localize ({READ}; told by its bytes, not its name)"
    )
    parser.add_argument("--url", default=DEFAULT_URL, help=f"server (default {DEFAULT_URL})")
    parser.add_argument("-k", type=int, default=4, help="best references to return (1..20)")
    parser.add_argument("--backend", default="surf", help="surf, icp_bp or emd")
    parser.add_argument("--map", dest="map_name", default=None, metavar="NAME",
                        help="the map to use, on a server of several (GET /maps)")  # fmt: skip


def cmd_localize(args: argparse.Namespace) -> int:
    if not args.image.is_file():
        print(f"no such image: {args.image}", file=sys.stderr)
        return 2
    if image_type(_head(args.image), args.image.name) is None:
        print(f"{args.image}: not a photo the server reads ({READ}: told by the file's "
              "first bytes, or its extension)", file=sys.stderr)  # fmt: skip
        return 2
    try:
        with httpx.Client(base_url=args.url, timeout=60.0) as client:
            status, body = post_frame(
                client, args.image, args.k, args.backend, map_name=getattr(args, "map_name", None)
            )
    except httpx.HTTPError as exc:
        print(f"cannot reach {args.url}: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(body, indent=2))
    return 0 if status == 200 else 1


def add_replay_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("folder", type=Path, help="folder of frames, played in name order")
    parser.add_argument("--hz", type=float, default=10.0, help="frames per second (default 10)")
    parser.add_argument("--url", default=DEFAULT_URL, help=f"server (default {DEFAULT_URL})")
    parser.add_argument("-k", type=int, default=4, help="best references per frame")
    parser.add_argument("--limit", type=int, default=None, help="play at most N frames")
    parser.add_argument("--map", dest="map_name", default=None, metavar="NAME",
                        help="the map to use, on a server of several (GET /maps)")  # fmt: skip
    parser.add_argument(
        "--session",
        default=None,
        metavar="ID",
        help="send the frames as one robot session (1-64 of A-Z a-z 0-9 _ -) and print the "
        "tracked answer beside each frame's own",
    )
    parser.add_argument(
        "--keep", action="store_true", help="with --session: do not delete the session at the end"
    )


def pose_line(path: Path, status: int, body: dict[str, Any], ms: float) -> str:
    if status != 200:
        return f"{path.name}  error {status}: {body.get('detail')}  ({ms:.0f} ms)"
    if not body.get("localized"):
        return f"{path.name}  not localized: {body.get('reason')}  ({ms:.0f} ms)"
    est = body["estimate"]
    p = est["position"]
    best = body["matches"][0]
    return (
        f"{path.name}  x={p['x']:.3f} y={p['y']:.3f} z={p['z']:.3f}  ({est['method']}; "
        f"best {best['name']} score {best['score']:.0f})  {ms:.0f} ms"
    )


def track_line(body: dict[str, Any]) -> str:
    """The tracked answer of a frame, for the replay's output."""
    tr = body.get("track")
    if not tr:
        return "track -"
    note = " (restarted: " + str(tr.get("reason")) + ")" if tr.get("restarted") else ""
    where = tr.get("name") or "-"
    state = "localized" if tr.get("localized") else "not localized"
    return (
        f"track {state} {where} conf {tr.get('confidence', 0.0):.2f} "
        f"on-map {tr.get('on_map', 0.0):.2f} frame {tr.get('frames')}{note}"
    )


def cmd_replay(args: argparse.Namespace) -> int:
    frames = sorted(p for p in args.folder.glob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
    if args.limit:
        frames = frames[: args.limit]
    if not frames:
        print(f"no frames in {args.folder} (files named {', '.join(SUFFIXES)})", file=sys.stderr)
        return 2
    if args.hz <= 0:
        print("--hz must be > 0", file=sys.stderr)
        return 2
    session = getattr(args, "session", None)
    if session is not None and not re.fullmatch(r"[A-Za-z0-9_-]{1,64}", session):
        print("--session must be 1-64 characters of A-Z a-z 0-9 _ -", file=sys.stderr)
        return 2
    period = 1.0 / args.hz
    latencies: list[float] = []
    localized = errors = tracked = 0
    try:
        with httpx.Client(base_url=args.url, timeout=60.0) as client:  # one kept-alive connection
            next_t = time.perf_counter()
            for path in frames:
                delay = next_t - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
                next_t = max(next_t + period, time.perf_counter())
                t0 = time.perf_counter()
                status, body = post_frame(
                    client, path, args.k, session=session, map_name=getattr(args, "map_name", None)
                )
                ms = (time.perf_counter() - t0) * 1e3
                latencies.append(ms)
                errors += status != 200
                localized += bool(status == 200 and body.get("localized"))
                line = pose_line(path, status, body, ms)
                if session and status == 200:
                    tracked += bool((body.get("track") or {}).get("localized"))
                    line += "  |  " + track_line(body)
                print(line, flush=True)
            if session and not getattr(args, "keep", False):
                name = getattr(args, "map_name", None)
                where = {} if name is None else {"map": name}
                client.delete(f"/sessions/{session}", params=where)
    except httpx.HTTPError as exc:
        print(f"cannot reach {args.url}: {exc}", file=sys.stderr)
        return 1
    pct = percentiles(latencies)
    n = len(latencies)
    print(f"frames {n}  localized {localized}/{n} ({100.0 * localized / n:.1f}%)  errors {errors}")
    if session:
        print(f"tracked localized {tracked}/{n} ({100.0 * tracked / n:.1f}%)")
    print(f"latency ms  p50 {pct['p50']:.1f}  p95 {pct['p95']:.1f}  p99 {pct['p99']:.1f}")
    return 0 if errors == 0 else 1
