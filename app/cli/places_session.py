"""`evaluate places --session`: the queries sent over HTTP as robot sessions.

A server on the map is started (``python -m app serve`` on a free loopback port, this
checkout's code) unless ``url`` names a running one. Over one kept-alive connection, as a
robot would, each session sends its frames as ``POST /localize?session=ID`` and is deleted
at the end:

1. the walk: every query in name order;
2. the kidnap: the first half, then the last fifth (``app.evaluation.track.kidnap_order``);
3. with outside photos (places the map does not cover): the first half, then those photos
   (the robot leaves the map), and those photos alone in a session of their own.

The figures are ``app.evaluation.track``'s; ``OUT/track.csv`` holds the walk frame by
frame (per-frame and tracked answers) and ``OUT/track.png`` shows it.
"""

from __future__ import annotations

import csv
import os
import subprocess
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from app.bench.harness import free_port, start_server, wait_ready
from app.client import content_type
from app.evaluation.calibration import reliability, write_reliability
from app.evaluation.figures import can_draw, pyplot
from app.evaluation.track import (
    TrackedFrame,
    kidnap_figures,
    kidnap_order,
    lost_figures,
    track_figures,
)
from app.maps.model import ReferenceMap


def post(
    client: httpx.Client, path: Path, session: str, backend: str = "surf", k: int = 5
) -> dict[str, Any]:
    """One frame of a session; a 503 (the server busy) is retried after its Retry-After."""
    body = path.read_bytes()
    for _ in range(60):
        resp = client.post(
            "/localize",
            params={"session": session, "k": k, "backend": backend},
            content=body,
            headers={"content-type": content_type(path)},
        )
        if resp.status_code != 503:
            break
        time.sleep(min(5.0, float(resp.headers.get("retry-after", "1"))))
    if resp.status_code != 200:
        raise RuntimeError(f"{path.name}: HTTP {resp.status_code}: {resp.text[:300]}")
    answer: dict[str, Any] = resp.json()
    return answer


def tracked_frame(ref_map: ReferenceMap, answer: dict[str, Any]) -> TrackedFrame:
    """The figures' view of one answer: the positions of the per-frame top match and of the
    tracked reference (looked up in the map by its id)."""
    matches = answer.get("matches") or []
    top = matches[0]["position"] if matches else None
    track = answer.get("track") or {}
    image_id = track.get("image_id")
    ms = (answer.get("timing_ms") or {}).get("track")
    return TrackedFrame(
        None if top is None else np.array([top["x"], top["y"], top["z"]], np.float64),
        bool(answer.get("localized")),
        None if image_id is None else np.asarray(ref_map.image(int(image_id)).position, float),
        bool(track.get("localized")),
        float(track.get("confidence") or 0.0),
        float("nan") if ms is None else float(ms),
    )


def evaluate_session(
    ref_map: ReferenceMap,
    map_dir: Path,
    queries: Sequence[tuple[str, Path, np.ndarray]],
    tolerance: float,
    out: Path,
    outside: Sequence[Path] = (),
    url: str | None = None,
    backend: str = "surf",
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """The track figures of the module docstring for ``queries`` (name, photo, true position
    (3,)) in walking order; writes OUT/track.csv and OUT/track.png."""
    n = len(queries)
    truth = np.stack([q[2] for q in queries]).astype(np.float64) if n else np.zeros((0, 3))
    order, jump = kidnap_order(n)
    half = n // 2
    plan: list[tuple[str, list[Path]]] = [("walk", [q[1] for q in queries])]
    if n >= 10:
        plan.append(("kidnap", [queries[i][1] for i in order]))
    if outside:
        plan.append(("lost", [q[1] for q in queries[:half]] + list(outside)))
        plan.append(("outside", list(outside)))
    total = sum(len(p) for _, p in plan)
    tag = f"eval-{os.getpid()}-{int(time.time())}"
    proc = None
    if url is None:
        port = free_port()
        url = f"http://127.0.0.1:{port}"
        proc = start_server(map_dir, port, workers=1, quiet=True)
    played: dict[str, list[TrackedFrame]] = {}
    state_bytes = None
    try:
        wait_ready(url, proc)
        done = 0
        with httpx.Client(base_url=url, timeout=300.0) as client:
            for name, paths in plan:
                session = f"{tag}-{name}"
                frames = []
                for path in paths:
                    answer = post(client, path, session, backend)
                    frames.append(tracked_frame(ref_map, answer))
                    done += 1
                    if progress is not None:
                        progress(done, total)
                if name == "walk":
                    state_bytes = client.get(f"/sessions/{session}").json().get("state_bytes")
                client.delete(f"/sessions/{session}")
                played[name] = frames
    finally:
        if proc is not None:
            proc.terminate()
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
    report = track_figures(played["walk"], truth, tolerance)
    report["track_state_bytes"] = state_bytes
    if "kidnap" in played:
        report["kidnap_frames"] = f"{order[0]}-{order[jump - 1]}, then {order[jump]}-{order[-1]}"
        after = played["kidnap"][jump:]
        report.update(kidnap_figures(after, truth[order[jump:]], tolerance))
    if outside:
        report.update(lost_figures(played["lost"][half:], played["outside"]))
    out.mkdir(parents=True, exist_ok=True)
    write_track_csv(out / "track.csv", queries, played["walk"], truth, tolerance)
    if can_draw():  # else report.json's figures_missing already says the PNGs are left out
        write_track_png(out / "track.png", played["walk"], truth, tolerance, report)
        write_both_reliabilities(out, played["walk"], truth, tolerance)
    return report


def write_both_reliabilities(
    out: Path, frames: Sequence[TrackedFrame], truth: np.ndarray, tolerance: float
) -> None:
    """reliability.png again, the track's confidence beside the single frame's (read back
    from queries.csv, which ``evaluate places`` wrote)."""
    curves = {}
    with open(out / "queries.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    if rows:
        conf = np.array([float(r["confidence"]) for r in rows])
        ok = np.array([r["recognised"] == "True" for r in rows])
        curves["single frame"] = reliability(conf, ok)
    td = np.array([_distance(fr.track_position, t) for fr, t in zip(frames, truth, strict=True)])
    curves["track"] = reliability(np.array([fr.confidence for fr in frames]), td <= tolerance)
    write_reliability(out / "reliability.png", curves)


def _distance(p: np.ndarray | None, t: np.ndarray) -> float:
    return float("nan") if p is None else float(np.linalg.norm(p - t))


def write_track_csv(
    path: Path,
    queries: Sequence[tuple[str, Path, np.ndarray]],
    frames: Sequence[TrackedFrame],
    truth: np.ndarray,
    tolerance: float,
) -> None:
    """One row per frame of the walk: distances of the per-frame and tracked answers."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(
            ["name", "frame_distance", "frame_localized", "frame_right", "track_distance",
             "track_localized", "track_right", "track_confidence", "track_ms"]
        )  # fmt: skip
        for (name, _, _), fr, t in zip(queries, frames, truth, strict=True):
            fd, td = _distance(fr.frame_position, t), _distance(fr.track_position, t)
            w.writerow(
                [name, f"{fd:.4g}", int(fr.frame_localized), int(fd <= tolerance),
                 f"{td:.4g}", int(fr.track_localized), int(td <= tolerance),
                 f"{fr.confidence:.4f}", f"{fr.track_ms:.3f}"]
            )  # fmt: skip


def write_track_png(
    path: Path,
    frames: Sequence[TrackedFrame],
    truth: np.ndarray,
    tolerance: float,
    report: dict[str, Any],
) -> None:
    """Distance to the truth frame by frame, per-frame answers against the track's."""
    plt = pyplot()
    fd = np.array([_distance(f.frame_position, t) for f, t in zip(frames, truth, strict=True)])
    td = np.array([_distance(f.track_position, t) for f, t in zip(frames, truth, strict=True)])
    loc = np.array([f.track_localized for f in frames], bool)
    x = np.arange(len(frames))
    fig, ax = plt.subplots(figsize=(8, 3.8), dpi=100)
    ax.plot(x, fd, ".", color="tab:grey", label="per frame (top match)")
    ax.plot(x, td, "-", color="tab:blue", linewidth=1, label="track")
    ax.plot(x[loc], td[loc], "o", color="tab:blue", markersize=3, label="track localized")
    ax.axhline(tolerance, color="tab:red", linestyle=":", label=f"tolerance {tolerance:g}")
    ax.set_yscale("symlog", linthresh=max(tolerance, 1e-9))
    ax.set_ylim(bottom=0)
    ax.set_xlabel("frame (name order)")
    ax.set_ylabel("distance to the true position")
    prec = report.get("track_precision")
    ax.set_title(
        f"track R@1 {report['track_recall_at_1']:.3f}, precision "
        f"{'-' if prec is None else f'{prec:.3f}'}; per frame R@1 "
        f"{report['session_recall_at_1']:.3f}"
    )
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def session_markdown(report: dict[str, Any]) -> str:
    """The robot-session section of report.md."""

    def f(key: str) -> str:
        v = report.get(key)
        return "-" if v is None else f"{v:.3f}" if isinstance(v, float) else str(v)

    lines = [
        "",
        "## As a robot session (`--session`, over HTTP)",
        "",
        "The queries in name order as one session (`POST /localize?session=ID`): the",
        "per-frame answer beside the session's track (`track.png`, `track.csv`).",
        "",
        "| | per frame | track |",
        "|---|---|---|",
        f"| R@1 | {f('session_recall_at_1')} | {f('track_recall_at_1')} |",
        f"| localized: true | {f('localized')} | {f('track_localized')} |",
        f"| precision | {f('precision')} | {f('track_precision')} |",
        f"| localized and right, share of all | {f('recall_at_precision')} "
        f"| {f('track_localized_recall')} |",
        f"| ECE of the confidence | {f('ece')} | {f('track_ece')} |",
        "",
        f"- kidnapped ({f('kidnap_frames')}): right again {f('kidnap_frames_to_right')} "
        f"frames after the jump, for good after {f('kidnap_frames_to_stay_right')}.",
        f"- track step: {f('track_ms_median')} ms median; state {f('track_state_bytes')} bytes.",
    ]
    if "lost_frames" in report:
        lines.append(
            f"- leaving the map ({f('lost_outside_photos')} outside photos): localized: false "
            f"for good after {f('lost_frames')} frames ({f('lost_localized')} localized); a "
            f"session of them alone: {f('outside_fresh_localized')} localized."
        )
    return "\n".join(lines) + "\n"
