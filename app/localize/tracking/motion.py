"""How a robot can move between two frames, read from the map: the motion model of a track.

A map's references in row order (acquisition sequence, then id) are the route the map was
recorded along. A robot that follows it moves some number of references per frame, at a
speed that it keeps for a while; between two frames it may also drift to a reference nearby
in space (the other side of the path, another round of the same place), and, rarely, be
carried anywhere (kidnapped).

The state of a track is a belief over (velocity, reference): ``velocities`` hypotheses of the
speed, in references per frame along the route (negative: the route walked backwards), times
the map's R references. ``predict`` moves it one frame (Thrun et al., Probabilistic Robotics,
ch. 2: the prediction step of a discrete Bayes filter):

1. the velocity changes to a neighbouring hypothesis with probability ``velocity_change``;
2. each velocity layer is shifted along the route by its speed (a fractional speed splits the
   mass between the two references around the target), or by the odometry when the robot
   sent one; mass that would cross a route break (a step much longer than the map's spacing,
   or a change of round) or run past a route's end leaves the route: the robot walked off
   the map (the track moves that share off the map) and the rest is renormalised;
3. ``diffusion`` of the mass moves to the references within 1.5 spacings in space;
4. ``jump`` of the mass is spread uniformly (a kidnapped robot can be anywhere).

Distances are in units of the map's ``spacing``: the median distance between consecutive
references of a route, so that the same settings fit a map recorded every metre and one
recorded every ten.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from app.maps.model import ReferenceMap


@dataclass(frozen=True)
class MotionConfig:
    """Parameters of the motion model.

    velocities: speed hypotheses in references per frame (a robot sending 5-10 frames a
    second past references a metre apart moves 0.1-0.3; one frame per reference is 1);
    velocity_change: probability per frame of moving to a neighbouring speed (0.005: a robot
    keeps its pace for ~200 frames on average, a walker or a vehicle on a route does);
    diffusion: share of the mass that moves to a neighbour in space each frame (the other
    side of the path, another round of the same place; 0.1); jump: share spread uniformly
    over the map each frame (a kidnap: at 1e-3, appearance alone at its strongest, e^2 a
    frame, moves the track to a new place within ln(R / jump) / 2 ~ 6 frames on a
    100-reference map, a verified frame within two);
    break_spacings: consecutive references farther apart than this many spacings are not one
    route; odometry_sigma: error of a sent odometry step, in spacings.

    The speed and diffusion values were chosen on the tuning split of the development walks
    (frames 0-49, docs/place-recognition.md, "As a robot session"); the figures quoted there
    are of the other half.
    """

    velocities: tuple[float, ...] = (-1.0, -0.5, 0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0)
    velocity_change: float = 0.005
    diffusion: float = 0.1
    jump: float = 1e-3
    break_spacings: float = 4.0
    odometry_sigma: float = 0.5

    def __post_init__(self) -> None:
        if not self.velocities:
            raise ValueError("velocities must not be empty")
        for name in ("velocity_change", "diffusion", "jump"):
            value = getattr(self, name)
            if not 0.0 <= value < 1.0:
                raise ValueError(f"{name} must be in [0, 1), got {value}")
        if self.break_spacings <= 1.0:
            raise ValueError(f"break_spacings must be > 1, got {self.break_spacings}")
        if self.odometry_sigma <= 0:
            raise ValueError(f"odometry_sigma must be > 0, got {self.odometry_sigma}")


@dataclass(frozen=True)
class Route:
    """The map's references as routes, and who is near whom.

    positions: (R, 3) float64 in row order; segment: (R,) int64 route segment of each row;
    spacing: the map's median step between consecutive references of a segment (> 0);
    direction: (R, 3) float64 unit vector along the route at each row (zero if unknown);
    step: (R,) float64 local distance to the next reference of the segment (spacing if none);
    near: (R, R) sparse row-stochastic, the references within 1.5 spacings of each row (the
    row itself when it has none); window(radius) sums a belief over references within a
    radius.
    """

    positions: np.ndarray
    segment: np.ndarray
    spacing: float
    direction: np.ndarray
    step: np.ndarray
    near: sp.csr_matrix
    _memo: dict[Any, Any] = field(default_factory=dict, repr=False, compare=False)

    @property
    def n(self) -> int:
        return int(self.positions.shape[0])

    def within(self, radius: float) -> sp.csr_matrix:
        """(R, R) 0/1 sparse: references within ``radius`` spacings of each row (itself too);
        computed once per radius."""
        key = ("within", float(radius))
        if key not in self._memo:
            self._memo[key] = _within(self.positions, radius * self.spacing)
        return self._memo[key]


def _within(positions: np.ndarray, radius: float) -> sp.csr_matrix:
    from scipy.spatial import cKDTree

    pairs = cKDTree(positions).query_pairs(radius, output_type="ndarray")
    n = positions.shape[0]
    rows = np.concatenate([pairs[:, 0], pairs[:, 1], np.arange(n)])
    cols = np.concatenate([pairs[:, 1], pairs[:, 0], np.arange(n)])
    return sp.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(n, n))


def build_route(
    positions: np.ndarray, rounds: np.ndarray | None = None, break_spacings: float = 4.0
) -> Route:
    """The route structure of (R, 3) positions in row order; ``rounds`` (R,) splits it too."""
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    n = pos.shape[0]
    steps = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    moving = steps[steps > 0]
    spacing = float(np.median(moving)) if moving.size else 1.0
    cut = steps > break_spacings * spacing
    if rounds is not None and n > 1:
        r = np.asarray(rounds)
        cut |= r[1:] != r[:-1]
    segment = np.concatenate([[0], np.cumsum(cut)]).astype(np.int64) if n else np.zeros(0, int)
    direction = np.zeros((n, 3))
    step = np.full(n, spacing)
    if n > 1:
        ok = ~cut & (steps > 0)  # a usable step from row i to row i + 1
        unit = np.zeros((n - 1, 3))
        unit[ok] = np.diff(pos, axis=0)[ok] / steps[ok, None]
        ahead = np.r_[ok, False]  # row i has a usable step to its successor
        behind = np.r_[False, ok] & ~ahead  # else from its predecessor (a segment's end)
        direction[ahead] = unit[ahead[:-1]]
        step[ahead] = steps[ahead[:-1]]
        prev = np.flatnonzero(behind) - 1
        direction[behind] = unit[prev]
        step[behind] = steps[prev]
    near = _within(pos, 1.5 * spacing) if n else sp.csr_matrix((0, 0))
    if n:
        near = near - sp.eye(n, format="csr")
        near.eliminate_zeros()
        alone = np.asarray(near.sum(axis=1)).ravel() == 0
        near = near + sp.diags(alone.astype(np.float64), format="csr")
        near = sp.diags(1.0 / np.asarray(near.sum(axis=1)).ravel()) @ near
    return Route(pos, segment, spacing, direction, step, sp.csr_matrix(near))


def shift(belief: np.ndarray, by: float, segment: np.ndarray) -> np.ndarray:
    """(R,) mass moved ``by`` references along the route (fractional: split between the two
    targets); mass whose target is off its segment is dropped."""
    n = belief.shape[0]
    out = np.zeros(n)
    lo = int(np.floor(by))
    frac = by - lo
    for off, w in ((lo, 1.0 - frac), (lo + 1, frac)):
        if w <= 0.0 or abs(off) >= n:
            continue
        if off == 0:
            out += w * belief
            continue
        src = slice(0, n - off) if off > 0 else slice(-off, n)
        dst = slice(off, n) if off > 0 else slice(0, n + off)
        same = segment[src] == segment[dst]
        out[dst] += w * np.where(same, belief[src], 0.0)
    return out


def shift_each(belief: np.ndarray, by: np.ndarray, segment: np.ndarray) -> np.ndarray:
    """(R,) mass of each row r moved ``by[r]`` references along the route (odometry)."""
    n = belief.shape[0]
    target = np.arange(n) + by
    lo = np.floor(target).astype(np.int64)
    frac = target - lo
    out = np.zeros(n)
    for dst, w in ((lo, 1.0 - frac), (lo + 1, frac)):
        ok = (dst >= 0) & (dst < n)
        ok[ok] &= segment[dst[ok]] == segment[ok]
        out += np.bincount(dst[ok], weights=w[ok] * belief[ok], minlength=n)
    return out


def velocity_transition(n: int, change: float) -> np.ndarray:
    """(V, V) row-stochastic: keep the speed, or move to a neighbouring one."""
    t = np.eye(n) * (1.0 - change)
    for i in range(n - 1):
        t[i, i + 1] += change / 2
        t[i + 1, i] += change / 2
    return t / t.sum(axis=1, keepdims=True)


def odometry_steps(route: Route, odometry: np.ndarray) -> np.ndarray:
    """(R,) the odometry (dx, dy, dz) in map units as a step along the route at each row."""
    along = route.direction @ np.asarray(odometry, dtype=np.float64)
    return along / route.step


def predict(
    route: Route, belief: np.ndarray, config: MotionConfig, odometry: np.ndarray | None = None
) -> tuple[np.ndarray, float]:
    """((V, R) belief one frame later, summing to 1; the share of the mass that stayed on the
    routes): steps 1-4 of the module docstring; a map with no references (R = 0) has nothing
    to move.

    The share that left (carried past a route's end or across a break) is the probability
    that the robot walked off the mapped routes this frame: the caller moves it off the map
    (``app.localize.tracking.filter``); the belief returned is given that it did not.
    """
    if belief.size == 0:
        return np.zeros_like(belief, dtype=np.float64), 1.0
    v = np.asarray(config.velocities, dtype=np.float64)
    b = velocity_transition(v.size, config.velocity_change).T @ belief
    if odometry is None:
        moved = np.stack([shift(b[i], float(v[i]), route.segment) for i in range(v.size)])
    else:
        steps = odometry_steps(route, odometry)
        # the odometry is evidence about the speed: P(step | v) ~ N(step; v, sigma)
        b = b * np.exp(-0.5 * ((v[:, None] - steps[None]) / config.odometry_sigma) ** 2)
        moved = np.stack([shift_each(b[i], steps, route.segment) for i in range(v.size)])
    before = float(b.sum())
    total = float(moved.sum())
    kept = min(1.0, total / before) if before > 0.0 else 0.0
    if total <= 0.0:  # every hypothesis left the routes: given that it did not, anywhere
        moved = np.full(belief.shape, 1.0)
        total = float(moved.sum())
    moved /= total
    d = config.diffusion
    if d > 0.0:
        if "near_t" not in route._memo:
            route._memo["near_t"] = sp.csr_matrix(route.near.T)
        moved = (1.0 - d) * moved + d * (route._memo["near_t"] @ moved.T).T
    return (1.0 - config.jump) * moved + config.jump / moved.size, kept


class _RouteCache:
    """Routes per map snapshot (a new generation replaces the old)."""

    def __init__(self, size: int = 4) -> None:
        self._lock = threading.Lock()
        self._items: list[tuple[ReferenceMap, float, Route]] = []
        self._size = size

    def get(self, ref_map: ReferenceMap, break_spacings: float) -> Route:
        with self._lock:
            for m, b, route in self._items:
                if m is ref_map and b == break_spacings:
                    return route
        records = [ref_map.image(int(i)) for i in np.asarray(ref_map.image_ids)]
        rounds = np.array([r.round for r in records], dtype=np.int64)
        route = build_route(np.asarray(ref_map.positions), rounds, break_spacings)
        with self._lock:
            self._items.append((ref_map, break_spacings, route))
            del self._items[: -self._size]
        return route


_ROUTES = _RouteCache()


def route_of(ref_map: ReferenceMap, config: MotionConfig | None = None) -> Route:
    """The route of a map snapshot, built once per snapshot."""
    return _ROUTES.get(ref_map, (config or MotionConfig()).break_spacings)
