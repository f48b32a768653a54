"""The source flags of ``map build``: a bag's topics and sampling, the camera's mounting, a
geodetic origin, and the importer options they make (``app.maps.importers.load_source``)."""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

BAG_FLAGS = (
    "image_topic", "pose_topic", "odom_topic", "gps_topic", "every_m", "mounting",
    "camera_info", "max_dt", "base_frame",
)  # fmt: skip


def add_source_flags(p: argparse.ArgumentParser) -> None:
    """The flags of a bag source (``--format rosbag``) and ``--origin``."""
    from app.maps.importers.rosbag import DEFAULT_EVERY_M, DEFAULT_MAX_DT

    g = p.add_argument_group("a robot's recording (--format rosbag: ROS 1 .bag, ROS 2 folder)")
    g.add_argument("--image-topic", default=None, help="camera topic (Image or CompressedImage)")
    g.add_argument("--pose-topic", default=None, help="positions: PoseStamped, ... topic")
    g.add_argument("--odom-topic", default=None, help="positions: nav_msgs/Odometry topic")
    g.add_argument("--gps-topic", default=None, help="positions: NavSatFix topic (ENU metres)")
    g.add_argument(
        "--every-m",
        type=float,
        default=None,
        help=f"a reference every D metres of travel (default {DEFAULT_EVERY_M}; 0: every frame)",
    )
    g.add_argument(
        "--mounting",
        type=float,
        nargs=7,
        default=None,
        metavar=("X", "Y", "Z", "QW", "QX", "QY", "QZ"),
        help="the camera in the body frame: centre (m) and camera-to-body quaternion "
        "(camera axes OpenCV's; a camera looking forward: 0 0 0 0.5 -0.5 0.5 -0.5); "
        "default: read from /tf_static",
    )
    g.add_argument("--camera-info", default=None, help="CameraInfo topic (default: beside it)")
    g.add_argument(
        "--max-dt",
        type=float,
        default=None,
        help=f"a frame needs a pose within this many seconds (default {DEFAULT_MAX_DT})",
    )
    g.add_argument(
        "--base-frame", default=None, help="body frame of a pose topic (default base_link)"
    )
    p.add_argument(
        "--origin",
        default=None,
        metavar="LAT,LON[,ALT]",
        help="WGS84 origin of the source's ENU frame: the map carries it and answers with geo "
        "positions (--gps-topic, --format exif-gps: default the first fix)",
    )


@contextlib.contextmanager
def source_options(args: argparse.Namespace, fmt: str) -> Iterator[dict[str, Any]]:
    """The importer options of ``args`` for format ``fmt``; a bag's frames are written to a
    folder beside ``--out`` (hard-linked into the map) that is removed afterwards."""
    from app.bags.tf import parse_mounting
    from app.geo import GeoOrigin

    opts: dict[str, Any] = {}
    if args.origin is not None:
        opts["origin"] = GeoOrigin.parse(args.origin)
    given = {k: getattr(args, k) for k in BAG_FLAGS if getattr(args, k, None) is not None}
    if fmt != "rosbag":
        if given:
            flags = ", ".join("--" + k.replace("_", "-") for k in given)
            raise ValueError(f"{flags} apply to --format rosbag only")
        yield opts
        return
    if "image_topic" not in given:
        raise ValueError("a bag needs --image-topic (the camera) and one of --pose-topic, "
                         "--odom-topic, --gps-topic")  # fmt: skip
    if "mounting" in given:
        given["mounting"] = parse_mounting(given["mounting"])
    out = Path(args.out)
    work = out.parent / f".{out.name}.frames-{os.getpid()}"
    shutil.rmtree(work, ignore_errors=True)
    try:
        yield {**opts, **given, "frames_dir": work}
    finally:
        shutil.rmtree(work, ignore_errors=True)
