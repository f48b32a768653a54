"""Localization answers as a ROS 2 bag (MCAP storage) that rviz, Foxglove and
robot_localization read: each answer a ``geometry_msgs/PoseWithCovarianceStamped`` in frame
``map`` (REP 105) at the stamp of the frame it answers, and its raw JSON beside it as a
``std_msgs/String``.

Covariance: 6x6 row-major over (x, y, z, rotation about x, y, z), m^2 and rad^2, as ROS
defines it; ``covariance_of`` reads one from an answer (36 numbers, 6x6, or a 3x3 position
block) or falls back to the caller's.
"""

from __future__ import annotations

from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from app.bags import require_rosbags

POSE = "geometry_msgs/msg/PoseWithCovarianceStamped"
STRING = "std_msgs/msg/String"


def covariance_of(value: Any, fallback: np.ndarray) -> np.ndarray:
    """(36,) float64 of an answer's covariance field (36 numbers or 6x6: as it is; 9 or 3x3:
    the position block, the rotation's from ``fallback``); ``fallback`` (36,) when absent or
    malformed."""
    out = np.asarray(fallback, np.float64).reshape(36).copy()
    if value is None:
        return out
    try:
        c = np.asarray(value, np.float64)
    except (TypeError, ValueError):
        return out
    if c.size == 36 and np.isfinite(c).all():
        return c.reshape(36)
    if c.size == 9 and np.isfinite(c).all():
        full = out.reshape(6, 6)
        full[:3, :3] = c.reshape(3, 3)
        return full.reshape(36)
    return out


def diagonal(position_var: float, rotation_var: float) -> np.ndarray:
    """(36,) a diagonal covariance: ``position_var`` m^2 on x, y, z, ``rotation_var`` rad^2
    on the three rotations."""
    return np.diag([position_var] * 3 + [rotation_var] * 3).reshape(36).astype(np.float64)


class AnswerBag:
    """A new ROS 2 MCAP bag of answers (a context manager); ``pose(topic, ...)`` and
    ``json(topic, ...)`` add one message each. The bag is complete once the block exits."""

    def __init__(self, path: Path | str) -> None:
        require_rosbags()
        self.path = Path(path)
        self._writer: Any = None
        self._conns: dict[str, Any] = {}

    def __enter__(self) -> AnswerBag:
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore

        if self.path.exists():
            raise FileExistsError(f"{self.path} exists; the answers go to a new bag")
        self._store = get_typestore(Stores.ROS2_HUMBLE)
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        value: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self._writer is not None:
            self._writer.close()  # what was written stays readable, also after an error
            self._writer = None

    def _put(self, topic: str, msgtype: str, stamp_ns: int, msg: Any) -> None:
        if topic not in self._conns:
            self._conns[topic] = self._writer.add_connection(topic, msgtype, typestore=self._store)
        self._writer.write(
            self._conns[topic], int(stamp_ns), self._store.serialize_cdr(msg, msgtype)
        )

    def pose(
        self,
        topic: str,
        stamp_ns: int,
        position: np.ndarray,
        orientation: np.ndarray,
        covariance: np.ndarray,
        frame: str = "map",
    ) -> None:
        """A PoseWithCovarianceStamped: position (3,), orientation (4,) qw..qz, covariance
        (36,) row-major."""
        t = self._store.types
        ns = int(stamp_ns)
        header = t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](
                sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000
            ),
            frame_id=frame,
        )
        p, q = np.asarray(position, np.float64), np.asarray(orientation, np.float64)
        pose = t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
            orientation=t["geometry_msgs/msg/Quaternion"](
                x=float(q[1]), y=float(q[2]), z=float(q[3]), w=float(q[0])
            ),
        )
        msg = t[POSE](
            header=header,
            pose=t["geometry_msgs/msg/PoseWithCovariance"](
                pose=pose, covariance=np.asarray(covariance, np.float64).reshape(36)
            ),
        )
        self._put(topic, POSE, ns, msg)

    def json(self, topic: str, stamp_ns: int, text: str) -> None:
        """A std_msgs/String holding ``text`` (an answer's JSON)."""
        self._put(topic, STRING, stamp_ns, self._store.types[STRING](data=text))
