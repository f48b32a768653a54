"""Descriptor storage shared by successive map snapshots, grown in place as images are added."""

from __future__ import annotations

import threading

import numpy as np

from app.describe.extract import ImageFeatures


class DescriptorBuffer:
    """Descriptor storage shared by successive snapshots: base rows then appended rows.

    Snapshots view ``buffer[:n]``; a newer snapshot only writes past every older one's ``n``,
    so older views never change. Capacity covers the delta allowed before compaction.
    """

    def __init__(self, buffer: np.ndarray, used: int) -> None:
        self.buffer = buffer
        self.used = used
        self.lock = threading.Lock()  # a write and a reload may append from two threads


def grow_descriptors(
    base: np.ndarray,
    nb: int,
    delta: list[tuple[int, ImageFeatures]],
    dim: int,
    parent: tuple[DescriptorBuffer | None, list[int], int] | None,
) -> DescriptorBuffer | None:
    """The descriptors of base (``nb`` rows) and delta, (N, dim) float32 in ``buffer[:N]``;
    None without a delta (the base array serves). ``parent`` is the previous snapshot's
    (buffer, delta image ids, descriptor count): its buffer is reused when this snapshot has
    the same delta or appends one image to it, and has room."""
    if not delta:
        return None
    extra = [f.descriptors for _, f in delta]
    need = nb + sum(len(d) for d in extra)
    g, pids, parent_used = parent if parent is not None else (None, [], 0)
    if g is not None:
        ids = [i for i, _ in delta]
        if ids == pids:
            return g  # same rows (a removal of a base image, new meta)
        with g.lock:
            if ids[:-1] == pids and g.used == parent_used and need <= len(g.buffer):
                g.buffer[g.used : need] = extra[-1]  # past every older snapshot's rows
                g.used = need
                return g
    buf = np.empty((need + max(50_000, nb // 4) + 4096, dim), np.float32)
    buf[:nb] = base
    start = nb
    for d in extra:
        buf[start : start + len(d)] = d
        start += len(d)
    return DescriptorBuffer(buf, need)
