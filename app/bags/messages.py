"""What this project reads from standard ROS messages, in its own conventions.

Quaternions come out scalar first (qw, qx, qy, qz; ROS writes x, y, z, w), positions as (3,)
float64, intrinsics as (4,) fx, fy, cx, cy in pixels. ROS 1 and ROS 2 spell some fields
differently (``CameraInfo.K`` and ``k``); both are read.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.errors import InvalidSource

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
IMAGE_TYPES = (IMAGE, COMPRESSED)
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
ODOMETRY = "nav_msgs/msg/Odometry"
POSE_TYPES = (
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
    ODOMETRY,
    "geometry_msgs/msg/TransformStamped",
)
NAV_SAT_FIX = "sensor_msgs/msg/NavSatFix"
TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")
TF_STATIC = "/tf_static"

# Raw encodings whose pixels are written as recorded (8 bits); others are converted by
# rosbags-image (Bayer, YUV, 16 bits...), and an encoding it does not know is refused.
NO_CONVERSION = {"mono8": None, "bgr8": None}


def quaternion_wxyz(q: Any) -> np.ndarray:
    """(4,) float64 qw, qx, qy, qz of a geometry_msgs/Quaternion, normalised; InvalidSource
    for a zero or non-finite one."""
    v = np.array([q.w, q.x, q.y, q.z], np.float64)
    norm = float(np.linalg.norm(v))
    if not np.isfinite(v).all() or norm < 1e-9:
        raise InvalidSource(f"quaternion {v.tolist()} is zero or not finite")
    v /= norm
    return v if v[0] >= 0 else -v


def pose_of(msg: Any) -> tuple[np.ndarray, np.ndarray]:
    """(position (3,), orientation (4,) qw..qz) of a pose-like message (``POSE_TYPES``): the
    body's pose in the message's frame."""
    if hasattr(msg, "transform"):  # TransformStamped
        t, q = msg.transform.translation, msg.transform.rotation
        return np.array([t.x, t.y, t.z], np.float64), quaternion_wxyz(q)
    pose = msg.pose
    if hasattr(pose, "pose"):  # Odometry, PoseWithCovarianceStamped
        pose = pose.pose
    p = pose.position
    return np.array([p.x, p.y, p.z], np.float64), quaternion_wxyz(pose.orientation)


def body_frame(msg: Any) -> str | None:
    """The frame a pose message gives the pose of (Odometry's and TransformStamped's
    ``child_frame_id``), None when the message does not say."""
    child = getattr(msg, "child_frame_id", "") or ""
    return child.lstrip("/") or None


@dataclass(frozen=True)
class CameraIntrinsics:
    """K of a CameraInfo: (4,) fx, fy, cx, cy in pixels of a (width, height) image; its
    distortion model and coefficients (the photos are used as recorded)."""

    k: np.ndarray
    width: int
    height: int
    distortion_model: str
    distortion: tuple[float, ...]

    def scaled_to(self, width: int, height: int) -> np.ndarray:
        """(4,) K for an image of another size (the same camera, resized)."""
        if (width, height) == (self.width, self.height) or not self.width or not self.height:
            return self.k.copy()
        sx, sy = width / self.width, height / self.height
        fx, fy, cx, cy = self.k
        # pixel centres sit at integers: a resize maps x to (x + 0.5) * s - 0.5
        return np.array([fx * sx, fy * sy, (cx + 0.5) * sx - 0.5, (cy + 0.5) * sy - 0.5])


def intrinsics_of(msg: Any) -> CameraIntrinsics:
    """The CameraInfo's intrinsics; InvalidSource when K is empty (an uncalibrated camera)."""
    k = np.asarray(getattr(msg, "k", None) if hasattr(msg, "k") else msg.K, np.float64)
    d = getattr(msg, "d", None) if hasattr(msg, "d") else getattr(msg, "D", ())
    if k.size != 9 or not np.isfinite(k).all() or k[0] <= 0 or k[4] <= 0:
        raise InvalidSource(f"CameraInfo has no calibration (K = {k.tolist()})")
    return CameraIntrinsics(
        np.array([k[0], k[4], k[2], k[5]], np.float64),
        int(msg.width),
        int(msg.height),
        str(msg.distortion_model),
        tuple(float(v) for v in np.asarray(d, np.float64)),
    )


def frame_file(msg: Any) -> tuple[bytes, str]:
    """(file bytes, suffix) of an image message: a CompressedImage's JPEG or PNG as recorded,
    a raw Image as a lossless PNG; InvalidSource for an encoding that cannot be read."""
    import cv2

    if hasattr(msg, "format"):  # CompressedImage
        data = bytes(msg.data)
        if data[:3] == b"\xff\xd8\xff":
            return data, ".jpg"
        if data[:8] == b"\x89PNG\r\n\x1a\n":
            return data, ".png"
        raise InvalidSource(
            f"compressed image of format {msg.format!r} is neither JPEG nor PNG; "
            "record the camera as JPEG or PNG, or as a raw sensor_msgs/Image"
        )
    img = raw_pixels(msg)
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise InvalidSource(f"image of encoding {msg.encoding!r} could not be encoded as PNG")
    return buf.tobytes(), ".png"


def raw_pixels(msg: Any) -> np.ndarray:
    """(H, W) or (H, W, 3) uint8 pixels of a raw sensor_msgs/Image (BGR for colour)."""
    from rosbags.image import image_to_cvimage
    from rosbags.image.image import ImageError

    enc = str(msg.encoding)
    if int(msg.width) <= 0 or int(msg.height) <= 0:
        raise InvalidSource(f"image of size {msg.width}x{msg.height} has no pixels")
    try:
        if enc in NO_CONVERSION:
            img = image_to_cvimage(msg)
        elif enc.startswith("mono") or enc.endswith("C1"):
            img = image_to_cvimage(msg, "mono8")
        else:
            img = image_to_cvimage(msg, "bgr8")
    except (ImageError, ValueError, TypeError) as exc:
        raise InvalidSource(
            f"unknown or unreadable image encoding {enc!r} ({exc}); readable: mono8, mono16, "
            "bgr8, rgb8, bgra8, rgba8, bayer_*, yuv422 and the 8UC/16UC types"
        ) from exc
    img = np.asarray(img)
    if img.dtype != np.uint8:  # 16 bits, floats: their full range onto 8 bits
        top = float(np.iinfo(str(img.dtype)).max) if img.dtype.kind in "iu" else 1.0
        img = np.clip(img.astype(np.float64) / top * 255.0, 0, 255).astype(np.uint8)
    return np.ascontiguousarray(img)


@dataclass(frozen=True)
class Fix:
    """One GNSS fix: WGS84 lat, lon (degrees), alt (m); ``problem`` says why it cannot be
    used (no fix, not a number), None when it can."""

    lat: float
    lon: float
    alt: float
    problem: str | None


def fix_of(msg: Any) -> Fix:
    """A NavSatFix as a ``Fix`` (status -1 is NO_FIX; NaN positions are refused)."""
    lat, lon, alt = float(msg.latitude), float(msg.longitude), float(msg.altitude)
    problem = None
    if int(msg.status.status) < 0:
        problem = "no fix (status NO_FIX)"
    elif not (math.isfinite(lat) and math.isfinite(lon)):
        problem = "a fix that is not a number (NaN latitude or longitude)"
    elif not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        problem = f"a fix outside the globe ({lat}, {lon})"
    elif not math.isfinite(alt):
        alt = float("nan")  # a 2-D fix: the height is unknown
    return Fix(lat, lon, alt, problem)


def transforms_of(msg: Any) -> list[tuple[str, str, np.ndarray, np.ndarray]]:
    """(parent, child, translation (3,), rotation qw..qz) of each transform of a TFMessage."""
    out = []
    for tf in msg.transforms:
        t, q = tf.transform.translation, tf.transform.rotation
        out.append(
            (
                str(tf.header.frame_id).lstrip("/"),
                str(tf.child_frame_id).lstrip("/"),
                np.array([t.x, t.y, t.z], np.float64),
                quaternion_wxyz(q),
            )
        )
    return out
