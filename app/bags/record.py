"""A bag of photos with their odometry, as a robot would have recorded them.

``record_bag`` writes a camera topic (CompressedImage with each photo's own bytes, or raw
``sensor_msgs/Image`` bgr8), its CameraInfo, the body's ``nav_msgs/Odometry`` at each
frame's stamp, optional GNSS fixes and the camera's mounting on ``/tf_static``, as a ROS 1
``.bag`` or a ROS 2 bag (sqlite3 or MCAP storage). The tests and ``bench bags`` make their
bags with it; it is also a way to try ``map build --format rosbag`` on a folder of photos.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.bags import require_rosbags
from app.bags.messages import CAMERA_INFO, COMPRESSED, IMAGE, NAV_SAT_FIX, ODOMETRY
from app.bags.tf import Rigid

STORAGES = ("ros1", "sqlite3", "mcap")


@dataclass(frozen=True)
class Recording:
    """What to record, one entry per frame: photos (N,) files; stamps (N,) int64 ns; body
    positions (M, 3) and orientations (M, 4) qw..qz of the odometry (None: no odometry) at
    odom_stamps (M,) (None: the frames' stamps, M = N);
    fixes (N, 3) lat, lon, alt or None, fix_status (N,) NavSatStatus (-1 NO_FIX, 0 FIX);
    intrinsics (4,) of the photos' size (None: no CameraInfo); mounting T_body_camera (None:
    no /tf_static); frame ids as a ROS driver names them."""

    photos: Sequence[Path]
    stamps: np.ndarray
    positions: np.ndarray | None = None
    orientations: np.ndarray | None = None
    fixes: np.ndarray | None = None
    fix_status: np.ndarray | None = None
    intrinsics: np.ndarray | None = None
    mounting: Rigid | None = None
    compressed: bool = True
    odom_stamps: np.ndarray | None = None
    camera_frame: str = "camera_optical"
    body_frame: str = "base_link"
    odom_frame: str = "odom"


def _time(types: Any, ns: int) -> Any:
    return types["builtin_interfaces/msg/Time"](
        sec=int(ns) // 1_000_000_000, nanosec=int(ns) % 1_000_000_000
    )


class _Types:
    """Message constructors of one typestore, with ROS 1's header seq and field spellings."""

    def __init__(self, store: Any, ros1: bool) -> None:
        self.store, self.ros1 = store, ros1
        self.t = store.types

    def header(self, ns: int, frame: str) -> Any:
        extra = {"seq": 0} if self.ros1 else {}
        return self.t["std_msgs/msg/Header"](**extra, stamp=_time(self.t, ns), frame_id=frame)

    def pose(self, p: np.ndarray, q: np.ndarray) -> Any:
        t = self.t
        return t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
            orientation=t["geometry_msgs/msg/Quaternion"](
                x=float(q[1]), y=float(q[2]), z=float(q[3]), w=float(q[0])
            ),
        )


def _stores(storage: str) -> tuple[Any, bool]:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    if storage == "ros1":
        store = get_typestore(Stores.ROS1_NOETIC)
        store.register(
            get_types_from_msg(
                "geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"
            )
        )
        return store, True
    return get_typestore(Stores.ROS2_HUMBLE), False


def _writer(path: Path, storage: str) -> Any:
    if storage == "ros1":
        from rosbags.rosbag1 import Writer as Writer1

        return Writer1(path)
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2

    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    return Writer2(path, version=9, storage_plugin=plugin)


def record_bag(
    out: Path | str,
    rec: Recording,
    storage: str = "mcap",
    image_topic: str = "/camera/image_raw",
    odom_topic: str = "/odom",
    gps_topic: str = "/gps/fix",
) -> Path:
    """Write ``rec`` to a new bag at ``out`` (a ``.bag`` file for ``ros1``, else a folder);
    ValueError for an unknown storage or an ``out`` that exists."""
    import cv2

    require_rosbags()
    if storage not in STORAGES:
        raise ValueError(f"storage must be one of {', '.join(STORAGES)}, got {storage!r}")
    out = Path(out)
    if out.exists():
        raise ValueError(f"{out} exists; a bag is written to a new path")
    store, ros1 = _stores(storage)
    ty = _Types(store, ros1)
    t = store.types
    ser = store.serialize_ros1 if ros1 else store.serialize_cdr
    base = image_topic.rsplit("/", 1)[0] or ""
    topic = image_topic + "/compressed" if rec.compressed else image_topic
    with _writer(out, storage) as w:
        conns: dict[str, Any] = {}

        def put(name: str, msgtype: str, ns: int, msg: Any) -> None:
            if name not in conns:
                conns[name] = w.add_connection(name, msgtype, typestore=store)
            w.write(conns[name], int(ns), ser(msg, msgtype))

        if rec.mounting is not None:
            q, p = rec.mounting.quaternion, rec.mounting.t
            tf = t["geometry_msgs/msg/TransformStamped"](
                header=ty.header(int(rec.stamps[0]), rec.body_frame),
                child_frame_id=rec.camera_frame,
                transform=t["geometry_msgs/msg/Transform"](
                    translation=t["geometry_msgs/msg/Vector3"](
                        x=float(p[0]), y=float(p[1]), z=float(p[2])
                    ),
                    rotation=t["geometry_msgs/msg/Quaternion"](
                        x=float(q[1]), y=float(q[2]), z=float(q[3]), w=float(q[0])
                    ),
                ),
            )
            put(
                "/tf_static",
                "tf2_msgs/msg/TFMessage",
                int(rec.stamps[0]),
                t["tf2_msgs/msg/TFMessage"](transforms=[tf]),
            )
        for i, (photo, ns) in enumerate(zip(rec.photos, rec.stamps, strict=True)):
            header = ty.header(int(ns), rec.camera_frame)
            data = Path(photo).read_bytes()
            img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
            if img is None and not rec.compressed:
                raise ValueError(f"{photo}: not an image")
            h, wd = img.shape[:2] if img is not None else (0, 0)  # bytes as they are
            if rec.compressed:
                fmt = "png" if data[:4] == b"\x89PNG" else "jpeg"
                msg = t[COMPRESSED](header=header, format=fmt, data=np.frombuffer(data, np.uint8))
                put(topic, COMPRESSED, ns, msg)
            else:
                msg = t[IMAGE](
                    header=header, height=h, width=wd, encoding="bgr8", is_bigendian=0,
                    step=wd * 3, data=np.ascontiguousarray(img).reshape(-1),
                )  # fmt: skip
                put(topic, IMAGE, ns, msg)
            if rec.intrinsics is not None:
                fx, fy, cx, cy = (float(v) for v in rec.intrinsics)
                k = np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1], np.float64)
                p = np.array([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0], np.float64)
                fields = ("D", "K", "R", "P") if ros1 else ("d", "k", "r", "p")
                info = t[CAMERA_INFO](
                    header=header, height=h, width=wd, distortion_model="plumb_bob",
                    **dict(zip(fields, (np.zeros(5), k, np.eye(3).reshape(-1), p), strict=True)),
                    binning_x=0, binning_y=0,
                    roi=t["sensor_msgs/msg/RegionOfInterest"](
                        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
                    ),
                )  # fmt: skip
                put(base + "/camera_info", CAMERA_INFO, ns, info)
            if rec.fixes is not None:
                status = 0 if rec.fix_status is None else int(rec.fix_status[i])
                lat, lon, alt = (float(v) for v in rec.fixes[i])
                fix = t[NAV_SAT_FIX](
                    header=ty.header(int(ns), "gps"),
                    status=t["sensor_msgs/msg/NavSatStatus"](status=status, service=1),
                    latitude=lat, longitude=lon, altitude=alt,
                    position_covariance=np.zeros(9), position_covariance_type=0,
                )  # fmt: skip
                put(gps_topic, NAV_SAT_FIX, ns, fix)
        if rec.positions is not None:
            odom_stamps = rec.stamps if rec.odom_stamps is None else rec.odom_stamps
            cov = np.zeros(36)
            zero = t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
            for i, ns in enumerate(odom_stamps):
                q = (
                    rec.orientations[i]
                    if rec.orientations is not None
                    else np.array([1.0, 0, 0, 0])
                )
                pose = ty.pose(rec.positions[i], q)
                twist = t["geometry_msgs/msg/Twist"](linear=zero, angular=zero)
                odom = t[ODOMETRY](
                    header=ty.header(int(ns), rec.odom_frame), child_frame_id=rec.body_frame,
                    pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
                    twist=t["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=cov),
                )  # fmt: skip
                put(odom_topic, ODOMETRY, ns, odom)
    return out
