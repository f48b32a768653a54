"""`python -m app bench bags --walks A B --out WORK`: maps from bags recognise as maps from
``poses.csv`` do, and a replay's bag holds exactly the HTTP answers.

Two walks of one route (folders of frames in walking order, frame i at x = i as on
GardensPoint) become each a csv source and a bag recorded at 10 Hz with odometry from the
frame index (``app.bags.record``): walk A a ROS 1 ``.bag`` of raw ``sensor_msgs/Image``
(lossless PNG of the decoded photo), walk B a ROS 2 MCAP bag of ``CompressedImage`` (the
JPEG as it is). Four maps are built (each walk from its bag with ``--every-m 1`` and from its
csv source; ``map build``'s defaults) and each is evaluated on the other walk's photos
(``evaluate places``, ``--tolerance``). Then walk B's bag is replayed (``client replay-bag
--rate 0``) against a server on walk A's bag map, and the answers' bag is read back with
rosbags' AnyReader: every localized answer must be one pose message at its frame's stamp
whose position is the answer's own.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--walks", type=Path, nargs=2, required=True, metavar=("A", "B"),
                   help="two walks of one route: folders of frames in walking order")  # fmt: skip
    p.add_argument("--out", type=Path, required=True, help="work folder (sources, bags, maps)")
    p.add_argument("--tolerance", type=float, default=2.0, help="R@1 tolerance (default 2)")
    p.add_argument("--reuse", action="store_true", help="keep what --out already holds")


def sources(walk: Path, out: Path, storage: str) -> tuple[Path, Path]:
    """(csv source, bag) of a walk: frame i at x = i, 10 Hz."""
    from app.bags.record import Recording, record_bag

    photos = sorted(p for p in walk.iterdir() if p.suffix.lower() in (".jpg", ".jpeg", ".png"))
    src = out / walk.name
    (src / "images").mkdir(parents=True, exist_ok=True)
    rows = ["name,label,x,y,z"]
    for i, p in enumerate(photos):
        if not (src / "images" / p.name).exists():
            (src / "images" / p.name).symlink_to(p.resolve())
        rows.append(f"{p.name},{walk.name},{i},0,0")
    (src / "poses.csv").write_text("\n".join(rows) + "\n")
    bag = out / (f"{walk.name}.bag" if storage == "ros1" else f"{walk.name}-mcap")
    if not bag.exists():
        n = len(photos)
        rec = Recording(
            photos, 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 100_000_000,
            positions=np.c_[np.arange(n, dtype=float), np.zeros((n, 2))],
            orientations=np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)), compressed=storage != "ros1",
        )  # fmt: skip
        record_bag(bag, rec, storage)
    return src, bag


def _run(argv: list[str]) -> None:
    print("$ python -m app " + " ".join(argv), flush=True)
    done = subprocess.run([sys.executable, "-m", "app", *argv], capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"failed ({done.returncode}): {done.stderr.strip()[-2000:]}")


def main(args: argparse.Namespace) -> int:
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    (a_src, a_bag), (b_src, b_bag) = (
        sources(args.walks[0], out, "ros1"),
        sources(args.walks[1], out, "mcap"),
    )
    topics = {a_bag: "/camera/image_raw", b_bag: "/camera/image_raw/compressed"}
    table = []
    for name, src, bag, other in (("A", a_src, a_bag, b_src), ("B", b_src, b_bag, a_src)):
        for kind, where in (("bag", bag), ("csv", src)):
            m = out / f"map-{name}-{kind}"
            if not (args.reuse and (m / "manifest.json").is_file()):
                extra = ["--format", "rosbag", "--image-topic", topics[bag], "--odom-topic",
                         "/odom", "--every-m", "1"] if kind == "bag" else []  # fmt: skip
                _run(
                    ["map", "build", str(where), *extra, "--out", str(m), "--quiet", "--overwrite"]
                )
            ev = out / f"eval-{name}-{kind}"
            if not (args.reuse and (ev / "report.json").is_file()):
                _run(["evaluate", "places", "--map", str(m), "--queries", str(other),
                      "--tolerance", str(args.tolerance), "--out", str(ev)])  # fmt: skip
            rep = json.loads((ev / "report.json").read_text())
            table.append((f"{name} ({kind}) -> {other.name}", rep))
    print("map -> queries | R@1 | R@5 | precision | localized")
    for label, rep in table:
        print(f"{label} | {rep['recall_at_1']:.2f} | {rep['recall_at_5']:.2f} | "
              f"{rep['precision']:.2f} | {rep['localized']}")  # fmt: skip
    for i in (0, 2):
        gap = abs(table[i][1]["recall_at_1"] - table[i + 1][1]["recall_at_1"])
        print(f"{table[i][0]} vs csv: R@1 differs by {gap:.3f}")
    return replay(out, b_bag, topics[b_bag])


def replay(out: Path, bag: Path, topic: str) -> int:
    """Replay ``bag`` against a server on map A's bag map; compare the answers' bag."""
    from app.bench.harness import free_port, start_server, wait_ready

    result = out / "replay-answers"
    if result.exists():
        import shutil

        shutil.rmtree(result)
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    proc = start_server(out / "map-A-bag", port, quiet=True)
    try:
        wait_ready(url, proc)
        _run(["client", "replay-bag", str(bag), "--image-topic", topic, "--odom-topic",
              "/odom", "--session", "bench-bags", "--out", str(result), "--url", url,
              "--rate", "0"])  # fmt: skip
    finally:
        proc.terminate()
        proc.wait(timeout=60)
    return compare(result)


def compare(result: Path) -> int:
    """Read an answers' bag back; 0 when every localized answer is its pose message."""
    from rosbags.highlevel import AnyReader

    from app.client.replay_bag import answer_poses

    got: dict[str, dict[int, Any]] = {}
    with AnyReader([result]) as reader:
        for conn, t, raw in reader.messages():
            got.setdefault(conn.topic, {})[t] = reader.deserialize(raw, conn.msgtype)
    answers = {t: json.loads(m.data) for t, m in got["/vpr/answer"].items()}
    bad = 0
    for t, body in answers.items():
        for topic, (p, _, cov) in answer_poses(body).items():
            msg = got.get(topic, {}).get(t)
            ok = msg is not None and np.allclose(
                [msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.position.z], p,
                rtol=0, atol=1e-12,
            ) and np.allclose(msg.pose.covariance, cov)  # fmt: skip
            bad += not ok
    n_loc = sum(bool(b.get("localized")) for b in answers.values())
    print(f"replay: {len(answers)} answers, {n_loc} localized, "
          f"{len(got.get('/vpr/pose', {}))} pose and {len(got.get('/vpr/track', {}))} track "
          f"messages, {bad} differ from their answer")  # fmt: skip
    return 0 if bad == 0 else 1
