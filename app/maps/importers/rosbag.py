"""Importer: a robot's recording, a ROS 1 ``.bag`` or a ROS 2 bag (sqlite3 or MCAP).

The camera topic (``sensor_msgs/Image`` or ``CompressedImage``) gives the photos; a reference
is taken every ``every_m`` metres of travel, not every frame. Where the camera was comes
from a pose topic (``PoseStamped``, ``PoseWithCovarianceStamped``, ``TransformStamped``), the
odometry (``nav_msgs/Odometry``) or GNSS fixes (``NavSatFix``, converted to ENU metres about
a stated origin, else the first fix; the map then carries that geodetic origin). Each
frame's pose is the body's at the frame's stamp (``app.bags.track.Track``, within ``max_dt``
seconds); frames without one are skipped and counted by reason. The camera's orientation is
the body's composed with its mounting T_body_camera, given or read from ``/tf_static``
(from the body frame, the odometry's ``child_frame_id`` or ``base_frame``, to the image's
``frame_id``); its intrinsics come from the camera's CameraInfo, scaled to the image's size.
With an orientation and intrinsics a photo has a full camera and the map triangulates its
points. Kept frames are written to ``frames_dir`` (a CompressedImage's bytes as recorded,
a raw image as PNG), which must outlive the build.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from app.bags.messages import (
    CAMERA_INFO,
    IMAGE_TYPES,
    NAV_SAT_FIX,
    ODOMETRY,
    POSE_TYPES,
    TF_STATIC,
    TF_TYPES,
    body_frame,
    fix_of,
    frame_file,
    intrinsics_of,
    pose_of,
    transforms_of,
)
from app.bags.read import Bag
from app.bags.tf import Rigid, StaticTree
from app.bags.track import Track, fixes_track
from app.errors import InvalidSource
from app.geo import GeoOrigin
from app.maps.model import MapSource, SourceImage
from app.rotations import matrix_from_quaternion, quaternion_from_matrix

DEFAULT_EVERY_M = 1.0
DEFAULT_MAX_DT = 0.1


def camera_info_topic(bag: Bag, image_topic: str) -> str | None:
    """The CameraInfo beside an image topic (``/cam/image_raw[/compressed]`` ->
    ``/cam/camera_info``), else the bag's only CameraInfo topic, else None."""
    base = image_topic.removesuffix("/compressed").rsplit("/", 1)[0]
    guess = f"{base}/camera_info"
    if bag.topics.get(guess) == CAMERA_INFO:
        return guess
    infos = bag.find([CAMERA_INFO])
    return infos[0] if len(infos) == 1 else None


def _pose_track(
    bag: Bag, topic: str, types: tuple[str, ...], role: str, max_dt: float
) -> tuple[Track, str | None]:
    bag.require(topic, types, role)
    samples: list[tuple[int, np.ndarray, np.ndarray | None]] = []
    child = None
    for t, msg in bag.read(topic):
        try:
            p, q = pose_of(msg)
        except InvalidSource as exc:
            raise InvalidSource(
                f"{bag.path}: topic {topic!r}, message {len(samples) + 1}: {exc}"
            ) from None
        if not np.isfinite(p).all():
            continue  # a pose that is not a number is no pose: the frames there are skipped
        child = child or body_frame(msg)
        samples.append((t, p, q))
    if not samples:
        raise InvalidSource(f"{bag.path}: topic {topic!r} has no usable pose")
    return Track.of(samples, max_dt), child


def _mounting(bag: Bag, given: Rigid | None, body: str, camera: str) -> tuple[Rigid | None, str]:
    """(T_body_camera or None, where it came from)."""
    if given is not None:
        return given, "--mounting"
    tf = [t for t in bag.find(list(TF_TYPES)) if t == TF_STATIC]
    if not tf:
        return None, "none: no --mounting and no /tf_static (positions only, no 6-DoF pose)"
    transforms = [x for _, msg in bag.read(TF_STATIC) for x in transforms_of(msg)]
    return StaticTree(transforms).lookup(body, camera), f"/tf_static {body} -> {camera}"


def load(
    root: Path | str,
    image_topic: str,
    frames_dir: Path | str,
    pose_topic: str | None = None,
    odom_topic: str | None = None,
    gps_topic: str | None = None,
    every_m: float = DEFAULT_EVERY_M,
    mounting: Rigid | None = None,
    origin: GeoOrigin | None = None,
    camera_info: str | None = None,
    max_dt: float = DEFAULT_MAX_DT,
    base_frame: str = "base_link",
) -> MapSource:
    """Read a bag into a MapSource (see the module docstring); InvalidSource says what is
    wrong with the bag or the topics asked for."""
    path = Path(root)
    given = [t for t in (pose_topic, odom_topic, gps_topic) if t]
    if len(given) != 1:
        raise InvalidSource(
            "give one source of positions: --pose-topic, --odom-topic or --gps-topic"
        )
    if not every_m >= 0 or not max_dt > 0:
        raise InvalidSource(f"--every-m must be >= 0 and --max-dt > 0, got {every_m}, {max_dt}")
    frames = Path(frames_dir)
    frames.mkdir(parents=True, exist_ok=True)
    summary: dict[str, Any] = {"bag": str(path), "image_topic": image_topic}
    with Bag(path) as bag:
        bag.require(image_topic, IMAGE_TYPES, "camera")
        body = base_frame
        dropped: Counter[str] = Counter()
        if gps_topic:
            bag.require(gps_topic, (NAV_SAT_FIX,), "GNSS positions")
            fixes = [(t, fix_of(m)) for t, m in bag.read(gps_topic)]
            track, origin, dropped = fixes_track(fixes, origin, max_dt, gps_topic)
            summary["positions"] = (
                f"{gps_topic} (ENU about {origin.lat}, {origin.lon}, {origin.alt})"
            )
        else:
            topic = pose_topic or odom_topic or ""
            types = POSE_TYPES if pose_topic else (ODOMETRY,)
            track, child = _pose_track(
                bag, topic, types, "poses" if pose_topic else "odometry", max_dt
            )
            body = child or base_frame
            summary["positions"] = topic
        if dropped:
            summary["fixes_left_out"] = dict(dropped)
        info_topic = camera_info or camera_info_topic(bag, image_topic)
        intr = None
        if info_topic:
            bag.require(info_topic, (CAMERA_INFO,), "camera intrinsics")
            first = next(bag.read(info_topic), None)
            intr = intrinsics_of(first[1]) if first else None
        summary["camera_info"] = info_topic
        if intr is not None and any(abs(d) > 1e-12 for d in intr.distortion):
            summary["distortion"] = (
                f"{intr.distortion_model} {list(intr.distortion)}: ignored, the photos are "
                "used as recorded (undistort them before recording for a better pose)"
            )
        images, skipped = _frames(
            bag, image_topic, track, every_m, frames, intr, body, mounting, summary
        )
    summary["skipped"] = dict(skipped)
    summary["kept"] = len(images)
    if not images:
        why = ", ".join(f"{n} {r}" for r, n in skipped.items()) or "the topic has no frames"
        raise InvalidSource(f"{path}: no frame of {image_topic!r} could be used ({why})")
    meta: dict[str, Any] = {"import": summary}
    if origin is not None:
        meta["geo_origin"] = origin.to_meta()
    return MapSource(images=tuple(images), name=path.stem, meta=meta)


def _frames(
    bag: Bag,
    topic: str,
    track: Track,
    every_m: float,
    frames: Path,
    intr: Any,
    body: str,
    given: Rigid | None,
    summary: dict[str, Any],
) -> tuple[list[SourceImage], Counter[str]]:
    """The kept frames as SourceImages, their files written, and the skipped ones by reason."""
    skipped: Counter[str] = Counter()
    images: list[SourceImage] = []
    mount: Rigid | None = None
    travelled, last = 0.0, None
    n = 0
    for stamp, msg in bag.read(topic):
        n += 1
        p, q, why = track.at(stamp)
        if p is None:
            skipped[why or "no pose"] += 1
            continue
        if last is not None:
            travelled += float(np.linalg.norm(p - last))
        last = p
        if images and travelled < every_m - 1e-9:
            skipped[f"within {every_m:g} m of the last reference"] += 1
            continue
        travelled = 0.0
        if not images and q is not None:
            camera = str(msg.header.frame_id).lstrip("/")
            mount, summary["mounting"] = _mounting(bag, given, body, camera)
        data, suffix = _frame(bag, topic, n, msg)
        name = f"frame{n:06d}{suffix}"
        (frames / name).write_bytes(data)
        position, orientation = p, None
        if q is not None and mount is not None:
            R = matrix_from_quaternion(q)
            position = p + R @ mount.t
            orientation = quaternion_from_matrix(R @ mount.R)
        k = None
        if intr is not None:
            h, w = _size(msg, data)
            k = intr.scaled_to(w, h)
        images.append(
            SourceImage(
                name=name, path=frames / name, position=position, label=topic,
                orientation=orientation, intrinsics=k, sequence=len(images) + 1,
                round=0,
            )
        )  # fmt: skip
    summary["frames"] = n
    return images, skipped


def _frame(bag: Bag, topic: str, n: int, msg: Any) -> tuple[bytes, str]:
    try:
        return frame_file(msg)
    except InvalidSource as exc:
        raise InvalidSource(f"{bag.path}: topic {topic!r}, frame {n}: {exc}") from None


def _size(msg: Any, data: bytes) -> tuple[int, int]:
    """(height, width) of a frame (a compressed one's from its file header)."""
    if not hasattr(msg, "format"):
        return int(msg.height), int(msg.width)
    import io

    from PIL import Image

    with Image.open(io.BytesIO(data)) as img:
        return int(img.size[1]), int(img.size[0])
