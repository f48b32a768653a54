"""A robot session's track state as compact bytes, what a session store keeps: a fixed
header (magic, sizes, frames, the mass on the map, the hub weight; TRK2 adds the session's
unverified / verified pseudo-counts) and the float32 belief, hub means and speed off the map,
zlib-compressed. States written as TRK1 (before the speed off the map and the counts were
kept) still decode.
"""

from __future__ import annotations

import struct
import zlib

import numpy as np

from app.localize.tracking.filter import TrackState

_HEADER = struct.Struct("<4sIIIddd")  # magic, R, V, frames, on_map, hub_weight, reserved
_COUNTS = struct.Struct("<dd")  # TRK2: the unverified / verified pseudo-counts
_MAGIC = b"TRK2"  # TRK1: before the speed off the map and the counts were kept
_MAGIC_V1 = b"TRK1"


def encode_state(state: TrackState) -> bytes:
    """The state as compact bytes (float32 arrays, zlib): what a session store keeps."""
    v, n = state.belief.shape
    head = _HEADER.pack(_MAGIC, n, v, state.frames, state.on_map, state.hub_weight, 0.0)
    counts = state.unverified or (0.0, 0.0)
    head += _COUNTS.pack(float(counts[0]), float(counts[1]))
    body = (
        np.ascontiguousarray(state.belief, np.float32).tobytes()
        + np.ascontiguousarray(state.hub, np.float32).tobytes()
        + np.ascontiguousarray(state.speed_off_map(), np.float32).tobytes()
    )
    return head + zlib.compress(body, 1)


def decode_state(data: bytes) -> TrackState:
    """Inverse of ``encode_state``; ValueError for bytes that are not a state."""
    if len(data) < _HEADER.size:
        raise ValueError("not a track state: too short")
    magic, n, v, frames, on, hub_weight, _ = _HEADER.unpack_from(data)
    if magic not in (_MAGIC, _MAGIC_V1):
        raise ValueError("not a track state: bad header")
    start, counts = _HEADER.size, None
    if magic == _MAGIC:
        if len(data) < start + _COUNTS.size:
            raise ValueError("not a track state: too short")
        a, b = _COUNTS.unpack_from(data, start)
        counts = (a, b) if min(a, b) > 0 else None
        start += _COUNTS.size
    try:
        body = zlib.decompress(data[start:])
    except zlib.error as exc:
        raise ValueError(f"not a track state: {exc}") from exc
    speeds = v if magic == _MAGIC else 0
    if len(body) != 4 * (v * n + n + speeds):
        raise ValueError("not a track state: wrong size")
    arr = np.frombuffer(body, dtype=np.float32)
    belief = arr[: v * n].reshape(v, n).copy()
    hub = arr[v * n : v * n + n].copy()
    off_speed = arr[v * n + n :].copy() if speeds else None
    return TrackState(belief, float(on), hub, float(hub_weight), int(frames), off_speed, counts)
