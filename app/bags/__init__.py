"""ROS bags, read and written with ``rosbags`` (pure Python, no ROS install).

``read``: a bag's topics and messages (ROS 1 ``.bag``, ROS 2 sqlite3 and MCAP), with errors
that name the topic, the type or the damage; ``messages``: what this project reads from the
standard messages (images, camera intrinsics, poses, odometry, GPS fixes, static
transforms); ``write``: localization answers as ``geometry_msgs/PoseWithCovarianceStamped``
plus their JSON, in a ROS 2 MCAP bag; ``record``: a bag of photos with their odometry, as a
robot would have recorded them (for tests and benchmarks).

``rosbags`` is the ``bags`` extra: it is imported inside these modules' functions, so the
server and the rest of the project run without it.
"""

from __future__ import annotations

from app.errors import VprError

MISSING = (
    "reading and writing ROS bags needs the `bags` extra: pip install -c constraints.txt "
    "-e '.[bags]' (rosbags, rosbags-image)"
)


class BagsMissing(VprError, ImportError):
    """``rosbags`` is not installed (the ``bags`` extra)."""


def require_rosbags() -> None:
    """BagsMissing, with the install command, when ``rosbags`` is not installed."""
    try:
        import rosbags  # noqa: F401
        import rosbags.image  # noqa: F401
    except ImportError as exc:
        raise BagsMissing(MISSING) from exc
