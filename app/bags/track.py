"""Where a robot was when each frame was taken: a track of timed poses or GNSS fixes.

A ``Track`` holds the body's samples in time order (stamps ns, positions (N, 3), orientations
(N, 4) qw..qz or None) and answers ``at(stamp)``: linear in position and spherical-linear in
orientation between the two samples around the stamp when they are at most ``2 max_dt``
apart, the nearest sample when it is within ``max_dt``, else nothing, with the reason.
GNSS fixes become positions in the ENU frame about a geodetic origin (``app.geo``).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from app.bags.messages import Fix
from app.errors import InvalidSource
from app.geo import GeoOrigin


def slerp(q0: np.ndarray, q1: np.ndarray, w: float) -> np.ndarray:
    """(4,) unit quaternion a share ``w`` (0..1) of the way from q0 to q1 (Shoemake 1985)."""
    d = float(np.dot(q0, q1))
    if d < 0:  # the shorter way round
        q1, d = -q1, -d
    if d > 0.9995:  # nearly equal: the straight line is exact enough and stable
        q = q0 + w * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(d)
    return (np.sin((1 - w) * theta) * q0 + np.sin(w * theta) * q1) / np.sin(theta)


@dataclass(frozen=True)
class Track:
    """Time-ordered samples of the body: stamps (N,) int64 ns, positions (N, 3) float64,
    orientations (N, 4) float64 qw..qz (None: positions only)."""

    stamps: np.ndarray
    positions: np.ndarray
    orientations: np.ndarray | None
    max_dt: float

    @staticmethod
    def of(samples: list[tuple[int, np.ndarray, np.ndarray | None]], max_dt: float) -> Track:
        """A track of (stamp, position, orientation or None) samples, in any order."""
        samples = sorted(samples, key=lambda s: s[0])
        has_q = bool(samples) and all(s[2] is not None for s in samples)
        return Track(
            np.array([s[0] for s in samples], np.int64),
            np.array([s[1] for s in samples], np.float64).reshape(-1, 3),
            np.array([s[2] for s in samples], np.float64).reshape(-1, 4) if has_q else None,
            max_dt,
        )

    def at(self, stamp: int) -> tuple[np.ndarray | None, np.ndarray | None, str | None]:
        """(position, orientation or None, None), or (None, None, why there is no pose)."""
        n = len(self.stamps)
        if n == 0:
            return None, None, "no pose at all"
        tol = int(round(self.max_dt * 1e9))
        i = int(np.searchsorted(self.stamps, stamp))
        if 0 < i < n and self.stamps[i] != stamp:
            a, b = i - 1, i
            gap = int(self.stamps[b] - self.stamps[a])
            if gap <= 2 * tol:
                w = (stamp - int(self.stamps[a])) / gap
                p = (1 - w) * self.positions[a] + w * self.positions[b]
                q = None
                if self.orientations is not None:
                    q = slerp(self.orientations[a], self.orientations[b], w)
                return p, q, None
        near = [j for j in (i - 1, i) if 0 <= j < n]
        j = min(near, key=lambda j: abs(int(self.stamps[j]) - stamp))
        if abs(int(self.stamps[j]) - stamp) <= tol:
            q = None if self.orientations is None else self.orientations[j].copy()
            return self.positions[j].copy(), q, None
        return None, None, f"no pose within {self.max_dt:g} s"


def fixes_track(
    fixes: list[tuple[int, Fix]], origin: GeoOrigin | None, max_dt: float, topic: str
) -> tuple[Track, GeoOrigin, Counter[str]]:
    """(track of ENU positions, the origin, counts of the fixes left out by reason) of the
    GNSS fixes; the origin is the first usable fix unless one is given. InvalidSource when
    no fix can be used."""
    dropped: Counter[str] = Counter(f.problem for _, f in fixes if f.problem)
    good = [(t, f) for t, f in fixes if f.problem is None]
    if not good:
        why = ", ".join(f"{n} {r}" for r, n in dropped.items()) or "no messages"
        raise InvalidSource(f"topic {topic!r} has no usable GNSS fix ({why})")
    if origin is None:
        t0, f0 = good[0]
        origin = GeoOrigin(f0.lat, f0.lon, f0.alt if np.isfinite(f0.alt) else 0.0)
    samples: list[tuple[int, np.ndarray, np.ndarray | None]] = []
    for t, f in good:
        h = f.alt if np.isfinite(f.alt) else origin.alt  # a 2-D fix: at the origin's height
        samples.append((t, origin.to_enu(f.lat, f.lon, h), None))
    return Track.of(samples, max_dt), origin, dropped
