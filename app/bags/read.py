"""An open ROS bag: its topics, checked for the types a role needs, and their messages.

ROS 1 bags are ``.bag`` files, ROS 2 bags folders with ``metadata.yaml`` (sqlite3 or MCAP
storage); ``rosbags.highlevel.AnyReader`` reads all three. Every problem is an
``InvalidSource`` whose message says what is wrong and what to try: a path that is no bag,
a damaged or truncated recording (also when the damage shows only while reading), a topic
that is missing (the bag's topics are listed) or of another type.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

from app.bags import require_rosbags
from app.errors import InvalidSource

REPAIR = (
    "a recording cut short or damaged? ROS 1: `rosbag reindex`; ROS 2: `ros2 bag reindex`, "
    "or `mcap recover` for MCAP"
)


def _short(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return text if len(text) < 200 else text[:197] + "..."


class Bag:
    """A bag opened for reading (a context manager): ``topics`` maps each topic to its type
    (``pkg/msg/Name``); ``read(topic)`` yields (stamp ns, message) in recorded order."""

    def __init__(self, path: Path | str) -> None:
        require_rosbags()
        self.path = Path(path)
        self._reader: Any = None
        self.topics: dict[str, str] = {}
        self.counts: dict[str, int] = {}

    def __enter__(self) -> Bag:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        if not self.path.exists():
            raise InvalidSource(f"{self.path}: no such bag")
        if self.path.is_dir() and not (self.path / "metadata.yaml").is_file():
            raise InvalidSource(
                f"{self.path}: a ROS 2 bag is a folder with metadata.yaml; this folder has none"
            )
        if self.path.is_file() and self.path.suffix != ".bag":
            raise InvalidSource(
                f"{self.path}: give a ROS 1 .bag file or a ROS 2 bag folder (with metadata.yaml)"
            )
        try:
            reader = AnyReader([self.path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
            reader.open()
        except Exception as exc:  # rosbags raises its own errors, struct and OS errors alike
            raise InvalidSource(
                f"{self.path}: cannot read the bag ({_short(exc)}); {REPAIR}"
            ) from exc
        self._reader = reader
        for conn in reader.connections:
            self.topics.setdefault(conn.topic, conn.msgtype)
            self.counts[conn.topic] = self.counts.get(conn.topic, 0) + int(conn.msgcount or 0)
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        value: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self._reader is not None:
            try:
                self._reader.close()
            except Exception:  # closing a damaged bag must not hide the first error
                pass
            self._reader = None

    def listing(self) -> str:
        """``topic (type)`` of every topic, for error messages."""
        return ", ".join(f"{t} ({m})" for t, m in sorted(self.topics.items())) or "none"

    def has(self, topic: str) -> bool:
        return topic in self.topics

    def require(self, topic: str, types: Sequence[str], role: str) -> str:
        """The type of ``topic``; InvalidSource when it is missing or not one of ``types``."""
        if topic not in self.topics:
            raise InvalidSource(
                f"{self.path}: no topic {topic!r} for the {role}; the bag has: {self.listing()}"
            )
        got = self.topics[topic]
        if got not in types:
            raise InvalidSource(
                f"{self.path}: topic {topic!r} is {got}, the {role} must be " + " or ".join(types)
            )
        return got

    def find(self, types: Sequence[str]) -> list[str]:
        """The topics of any of ``types``, sorted."""
        return sorted(t for t, m in self.topics.items() if m in types)

    def read(self, topic: str) -> Iterator[tuple[int, Any]]:
        """(stamp ns, message) of a topic: the header's stamp when it has one (the time the
        data was taken), else the time the bag recorded it."""
        reader = self._reader
        if reader is None:
            raise RuntimeError("Bag.read outside its `with` block")
        conns = [c for c in reader.connections if c.topic == topic]
        n = 0
        stream = reader.messages(connections=conns)
        while True:
            try:
                item = next(stream, None)
                if item is None:
                    return
                conn, t_bag, raw = item
                msg = reader.deserialize(raw, conn.msgtype)
            except InvalidSource:
                raise
            except Exception as exc:
                raise InvalidSource(
                    f"{self.path}: topic {topic!r} is damaged after {n} message(s) "
                    f"({_short(exc)}); {REPAIR}"
                ) from exc
            n += 1
            yield stamp_of(msg, int(t_bag)), msg


def stamp_of(msg: Any, fallback: int) -> int:
    """Nanoseconds of a message's header stamp; ``fallback`` when it has none (or zero)."""
    header = getattr(msg, "header", None)
    stamp = getattr(header, "stamp", None)
    if stamp is None:
        return fallback
    ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    return ns if ns > 0 else fallback
