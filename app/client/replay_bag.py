"""``client replay-bag BAG --image-topic T [--odom-topic O] --session ID --out RESULT``.

Plays a bag's camera frames to a server the way the robot recorded them: at their recorded
rate (``--rate 2``: twice as fast; ``--rate 0``: as fast as answers come), one kept-alive
connection, as one robot session, with the odometry increments since the last frame
(``dx, dy, dz`` from the odometry at each frame's stamp) when an odometry topic is given.
Every answer goes into RESULT, a new ROS 2 bag (MCAP) that ``rosbags``' AnyReader, rviz,
Foxglove and robot_localization read (``app.bags.write``):

- ``/vpr/pose``: the frame's answer as ``geometry_msgs/PoseWithCovarianceStamped`` in frame
  ``map`` at the frame's stamp: the 6-DoF pose where there is one, else the place's position
  (the estimate) with an unknown orientation; only for answers that are ``localized``.
- ``/vpr/track``: the session's track, when it is localized.
- ``/vpr/answer``: every answer's raw JSON (``std_msgs/String``), errors included.

Covariance: the answer's own (``pose.covariance``, ``track.covariance``) when it has one;
else, for a PnP pose, sigma 0.5 m and 5 degrees (the coarse bound of the pose evaluation,
``evaluate pose``: a pose beyond it counts as wrong), and for a place's position sigma
``--place-sigma`` m (default 5: a localized place answer lies within 2.5 reference spacings
of the truth, 5 m at a reference every 2 m) with a rotation variance of 1e6 rad^2, i.e. not
known. With ``--mounting`` the pose is the body's (the camera's composed with the inverse
of its mounting), as robot_localization expects; without, it is the camera's.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from app.client import DEFAULT_URL, percentiles, pose_line, track_line

POSE_TOPIC, TRACK_TOPIC, ANSWER_TOPIC = "/vpr/pose", "/vpr/track", "/vpr/answer"
POSE_SIGMA_M, POSE_SIGMA_DEG = 0.5, 5.0
PLACE_SIGMA_M, UNKNOWN_ROTATION_VAR = 5.0, 1e6
TYPES = {".jpg": "image/jpeg", ".png": "image/png"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", type=Path, help="ROS 1 .bag or ROS 2 bag folder")
    p.add_argument("--image-topic", required=True, help="camera topic (Image or CompressedImage)")
    p.add_argument("--odom-topic", default=None, help="nav_msgs/Odometry: dx, dy, dz per frame")
    p.add_argument("--session", required=True, metavar="ID", help="robot session id")
    p.add_argument("--out", type=Path, required=True, help="the answers' bag (a new folder)")
    p.add_argument("--url", default=DEFAULT_URL, help=f"server (default {DEFAULT_URL})")
    p.add_argument("--rate", type=float, default=1.0, help="x recorded speed; 0: no waiting")
    p.add_argument("--map", dest="map_name", default=None, metavar="NAME",
                   help="the map to use, on a server of several (GET /maps)")  # fmt: skip
    p.add_argument("-k", type=int, default=4, help="best references per frame")
    p.add_argument("--limit", type=int, default=None, help="play at most N frames")
    p.add_argument(
        "--place-sigma",
        type=float,
        default=PLACE_SIGMA_M,
        help=f"sigma (m) of a place's position without a pose (default {PLACE_SIGMA_M})",
    )
    p.add_argument(
        "--mounting",
        type=float,
        nargs=7,
        default=None,
        metavar=("X", "Y", "Z", "QW", "QX", "QY", "QZ"),
        help="the camera in the body frame: write the body's pose instead of the camera's",
    )
    p.add_argument("--keep", action="store_true", help="do not delete the session at the end")


def _check(args: argparse.Namespace) -> str | None:
    """What is wrong with the arguments, or None."""
    if not re.fullmatch(r"[A-Za-z0-9_-]{1,64}", args.session):
        return "--session must be 1-64 characters of A-Z a-z 0-9 _ -"
    if not (math.isfinite(args.rate) and args.rate >= 0):
        return "--rate must be >= 0 (0: as fast as answers come)"
    if not (math.isfinite(args.place_sigma) and args.place_sigma > 0):
        return "--place-sigma must be > 0 metres"
    if args.out.exists():
        return f"{args.out} exists; the answers go to a new bag"
    return None


def main(args: argparse.Namespace) -> int:
    from app.bags.read import Bag
    from app.bags.tf import parse_mounting
    from app.errors import InvalidSource

    problem = _check(args)
    if problem is None and args.mounting is not None:
        try:
            args.mounting = parse_mounting(args.mounting)
        except ValueError as exc:
            problem = str(exc)
    if problem:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    try:
        with Bag(args.bag) as bag:
            return _play(bag, args)
    except (InvalidSource, FileExistsError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except ImportError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def _odometry(bag: Any, topic: str | None) -> Any:
    from app.bags.messages import ODOMETRY, pose_of
    from app.bags.track import Track

    if topic is None:
        return None
    bag.require(topic, (ODOMETRY,), "odometry")
    return Track.of([(t, *pose_of(m)) for t, m in bag.read(topic)], 0.1)


def _play(bag: Any, args: argparse.Namespace) -> int:
    from app.bags.messages import IMAGE_TYPES

    bag.require(args.image_topic, IMAGE_TYPES, "camera")
    odom = _odometry(bag, args.odom_topic)
    name = getattr(args, "map_name", None)
    where = {} if name is None else {"map": name}
    try:
        with httpx.Client(base_url=args.url, timeout=60.0) as client:
            problem = _map_problem(client, name)
            if problem:
                print(f"error: {problem}", file=sys.stderr)
                return 2
            return _send(bag, args, client, odom, where)
    except httpx.HTTPError as exc:
        print(f"cannot reach {args.url}: {exc}", file=sys.stderr)
        return 1


def _map_problem(client: httpx.Client, name: str | None) -> str | None:
    """Why the server cannot take this replay's frames on its map (GET /maps), or None:
    told before anything is sent or written."""
    resp = client.get("/maps")
    if resp.status_code != 200:
        return None  # an older server without GET /maps: its answers will say
    names = [m.get("name") for m in resp.json().get("maps", [])]
    if name is None and len(names) > 1:
        return f"the server serves several maps ({', '.join(names)}); name one with --map"
    if name is not None and name not in names:
        return f"the server serves no map {name!r} (it serves {', '.join(names)})"
    return None


def _send(
    bag: Any, args: argparse.Namespace, client: httpx.Client, odom: Any, where: dict[str, str]
) -> int:
    from app.bags.messages import frame_file
    from app.bags.write import AnswerBag

    latencies: list[float] = []
    n = localized = errors = poses = 0
    last: np.ndarray | None = None
    try:
        with AnswerBag(args.out) as out:
            t0_wall = time.perf_counter()
            t0_bag: int | None = None
            for stamp, msg in bag.read(args.image_topic):
                if args.limit is not None and n >= args.limit:
                    break
                n += 1
                t0_bag = stamp if t0_bag is None else t0_bag
                if args.rate > 0:  # the recorded rhythm, scaled
                    delay = t0_wall + (stamp - t0_bag) / 1e9 / args.rate - time.perf_counter()
                    if delay > 0:
                        time.sleep(delay)
                data, suffix = frame_file(msg)
                params: dict[str, Any] = {"k": args.k, "session": args.session, **where}
                here = None if odom is None else odom.at(stamp)[0]
                if here is not None and last is not None:
                    params.update(dx=float(here[0] - last[0]), dy=float(here[1] - last[1]),
                                  dz=float(here[2] - last[2]))  # fmt: skip
                last = here if here is not None else last
                t = time.perf_counter()
                resp = client.post("/localize", params=params, content=data,
                                   headers={"content-type": TYPES[suffix]})  # fmt: skip
                ms = (time.perf_counter() - t) * 1e3
                latencies.append(ms)
                out.json(ANSWER_TOPIC, stamp, resp.text)
                body = _body(resp)
                errors += resp.status_code != 200
                if resp.status_code == 200 and body.get("localized"):
                    localized += 1
                poses += write_answer(out, stamp, resp.status_code, body, args)
                line = pose_line(Path(f"frame {n}"), resp.status_code, body, ms)
                if resp.status_code == 200:
                    line += "  |  " + track_line(body)
                print(line, flush=True)
            if not args.keep:
                client.delete(f"/sessions/{args.session}", params=where)
    except httpx.HTTPError as exc:
        print(f"cannot reach {args.url}: {exc}", file=sys.stderr)
        return 1
    if n == 0:
        print(f"error: topic {args.image_topic!r} has no frames", file=sys.stderr)
        return 2
    pct = percentiles(latencies)
    print(f"frames {n}  localized {localized}/{n}  errors {errors}  pose messages {poses}")
    print(f"latency ms  p50 {pct['p50']:.1f}  p95 {pct['p95']:.1f}  p99 {pct['p99']:.1f}")
    print(f"answers in {args.out}: {POSE_TOPIC}, {TRACK_TOPIC}, {ANSWER_TOPIC}")
    return 0 if errors == 0 else 1


def _body(resp: httpx.Response) -> dict[str, Any]:
    try:
        body = resp.json()
    except ValueError:
        return {"detail": resp.text}
    return body if isinstance(body, dict) else {"detail": body}


def answer_poses(body: dict[str, Any], place_sigma: float = PLACE_SIGMA_M) -> dict[str, Any]:
    """{topic: (position (3,), orientation (4,) qw..qz, covariance (36,))} of one localize
    answer: the frame's (pose, else the place's position) when localized, the track's when
    it is localized (see the module docstring for the covariances)."""
    from app.bags.write import covariance_of, diagonal

    place = diagonal(place_sigma**2, UNKNOWN_ROTATION_VAR)
    out: dict[str, Any] = {}
    if body.get("localized"):
        pose = body.get("pose")
        if pose:
            fallback = diagonal(POSE_SIGMA_M**2, math.radians(POSE_SIGMA_DEG) ** 2)
            out[POSE_TOPIC] = (_xyz(pose["position"]), np.asarray(pose["orientation"], np.float64),
                               covariance_of(pose.get("covariance"), fallback))  # fmt: skip
        elif body.get("estimate"):
            est = body["estimate"]
            out[POSE_TOPIC] = (_xyz(est["position"]), np.array([1.0, 0, 0, 0]),
                               covariance_of(est.get("covariance"), place))  # fmt: skip
    track = body.get("track") or {}
    if track.get("localized") and track.get("position"):
        out[TRACK_TOPIC] = (_xyz(track["position"]), np.array([1.0, 0, 0, 0]),
                            covariance_of(track.get("covariance"), place))  # fmt: skip
    return out


def _xyz(p: dict[str, float]) -> np.ndarray:
    return np.array([p["x"], p["y"], p["z"]], np.float64)


def write_answer(out: Any, stamp: int, status: int, body: dict[str, Any], args: Any) -> int:
    """Write an answer's poses (``answer_poses``) at ``stamp``; how many were written."""
    from app.rotations import matrix_from_quaternion, quaternion_from_matrix

    if status != 200:
        return 0
    written = 0
    for topic, (p, q, cov) in answer_poses(body, args.place_sigma).items():
        mount = args.mounting
        if mount is not None and topic == POSE_TOPIC and body.get("pose"):
            R = matrix_from_quaternion(q) @ mount.R.T  # T_map_body = T_map_cam T_cam_body
            p, q = p - R @ mount.t, quaternion_from_matrix(R)
        out.pose(topic, stamp, p, q, cov)
        written += 1
    return written
