"""A robot's frames localized as a sequence: a Bayes filter over the map's references.

Two beliefs are kept per session (Thrun et al., Probabilistic Robotics, ch. 2; the off-map
state after Xu et al., "Probabilistic appearance-invariant topometric localization with new
place awareness", RA-L 2021):

- *where*: a (velocity, reference) belief given that the robot is on the map, moved by the
  motion model (``app.localize.tracking.motion``) and weighted by each frame's appearance and
  verification (``app.localize.evidence``);
- *whether*: the probability ``on_map`` that the robot is on the map at all, a two-state
  chain (leave with ``leave``, come back with ``enter`` per frame) weighted by how well the
  frame verifies where the first belief expects the robot, and by how much better the
  expected place scores than an average one (an off-map photo scores no reference better
  than chance once the session's hubs are subtracted).

Appearance says where, verification says whether: photos of unknown places favour the same
few references frame after frame (hubs), so appearance alone could make an off-map robot
look like a robot standing still in front of a hub; it is the absent verification that tells
them apart. A frame that gave no evidence (too few features) only moves the beliefs.

The answer to a frame (``TrackEstimate``) is the reference whose neighbourhood (within
``radius`` spacings) holds the most belief: the answer most likely to lie within that
radius of the truth (the Bayes decision for an answer judged right within it), with the
confidence ``on_map`` times that mass, and ``localized`` when the confidence reaches
``threshold``. Only past frames are used.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field

import numpy as np

from app.localize.evidence import Evidence
from app.localize.tracking.likelihood import EvidenceConfig, frame_likelihood
from app.localize.tracking.motion import MotionConfig, Route, predict


@dataclass(frozen=True)
class TrackConfig:
    """The filter's parameters: motion, evidence, the on/off chain and the decision.

    leave / enter: per-frame probabilities of leaving the map and of coming back; threshold:
    confidence from which the track says ``localized``; radius: the neighbourhood, in
    spacings, that counts as one place (2.5: a frame a spacing or two off is the same place).
    """

    motion: MotionConfig = field(default_factory=MotionConfig)
    evidence: EvidenceConfig = field(default_factory=EvidenceConfig)
    leave: float = 0.02
    enter: float = 0.1
    threshold: float = 0.9
    radius: float = 2.5

    def __post_init__(self) -> None:
        for name in ("leave", "enter"):
            value = getattr(self, name)
            if not 0.0 < value < 1.0:
                raise ValueError(f"{name} must be in (0, 1), got {value}")
        if not 0.0 < self.threshold <= 1.0:
            raise ValueError(f"threshold must be in (0, 1], got {self.threshold}")
        if self.radius <= 0:
            raise ValueError(f"radius must be > 0, got {self.radius}")


@dataclass(frozen=True)
class TrackState:
    """A session's beliefs after ``frames`` frames.

    belief: (V, R) float32 over (velocity, reference), sums to 1; on_map: probability of
    being on the map; hub: (R,) float32 running mean z of each reference, hub_weight its
    bias correction (1 - (1 - a)^n, Kingma & Ba 2015); frames: frames seen.
    """

    belief: np.ndarray
    on_map: float
    hub: np.ndarray
    hub_weight: float
    frames: int

    @property
    def n_refs(self) -> int:
        return int(self.belief.shape[1])

    @property
    def nbytes(self) -> int:
        return int(self.belief.nbytes + self.hub.nbytes)


@dataclass(frozen=True)
class TrackEstimate:
    """The track's answer: row of the reference, its confidence, the belief's position.

    position: (3,) float64 belief-weighted mean position of the row's neighbourhood;
    velocity: the belief's mean speed, references per frame; top: ((row, mass), ...) the
    best neighbourhoods, best first.
    """

    localized: bool
    row: int
    confidence: float
    on_map: float
    position: np.ndarray
    velocity: float
    frames: int
    top: tuple[tuple[int, float], ...]


def initial_state(n_refs: int, config: TrackConfig) -> TrackState:
    """Before the first frame: every (velocity, reference) alike, on the map or not alike."""
    v = len(config.motion.velocities)
    belief = np.full((v, n_refs), 1.0 / max(1, v * n_refs), dtype=np.float32)
    return TrackState(belief, 0.5, np.zeros(n_refs, np.float32), 0.0, 0)


def update(
    route: Route,
    state: TrackState | None,
    evidence: Evidence | None,
    config: TrackConfig,
    odometry: np.ndarray | None = None,
) -> tuple[TrackState, TrackEstimate]:
    """One frame: predict (not before the first frame), weigh by the evidence, answer.

    Raises ValueError when the evidence or the state does not cover the route's references.
    """
    n = route.n
    if state is None:
        state = initial_state(n, config)
    if state.n_refs != n or (evidence is not None and evidence.n != n):
        got = evidence.n if evidence is not None and evidence.n != n else state.n_refs
        raise ValueError(f"track over {n} references given {got}; start the track over")
    belief = state.belief.astype(np.float64)
    on = state.on_map
    if state.frames:
        belief = predict(route, belief, config.motion, odometry)
        on = on * (1.0 - config.leave) + (1.0 - on) * config.enter
    hub, hub_weight = state.hub, state.hub_weight
    if evidence is not None and n:
        alpha = 1.0 / config.evidence.hub_frames
        mean_z = hub / hub_weight if hub_weight > 0 else None
        lik = frame_likelihood(evidence, mean_z, config.evidence)
        place = belief.sum(axis=0)
        log_w = lik.appearance + lik.verified
        w = np.exp(log_w - log_w.max())
        # whether: verification where the robot is expected, and how much better the
        # expected place looks than an average one
        e = np.exp(lik.appearance - lik.appearance.max())
        ratio = float(place @ lik.on_map) * float(place @ e) / float(e.mean())
        on = on * ratio / (on * ratio + (1.0 - on))
        belief = belief * w[None, :]
        belief /= belief.sum()
        hub = ((1.0 - alpha) * hub + alpha * lik.z).astype(np.float32)
        hub_weight = 1.0 - (1.0 - alpha) * (1.0 - hub_weight)
    new = TrackState(belief.astype(np.float32), float(on), hub, hub_weight, state.frames + 1)
    return new, estimate(route, new, config)


def estimate(route: Route, state: TrackState, config: TrackConfig, top: int = 3) -> TrackEstimate:
    """The answer a state gives (module docstring); ``top`` neighbourhoods listed."""
    belief = state.belief.astype(np.float64)
    place = belief.sum(axis=0)
    if place.size == 0:
        return TrackEstimate(False, -1, 0.0, state.on_map, np.zeros(3), 0.0, state.frames, ())
    win = route.within(config.radius)
    ptr, idx = win.indptr, win.indices
    mass = win @ place
    # the reference most likely within ``radius`` of the truth (that likelihood is the
    # confidence); of ones equal but for the jump's uniform share (a larger neighbourhood
    # holds more of it), the most believed itself
    order = np.lexsort((-place, -mass))
    tie = np.flatnonzero(mass >= mass.max() - 2.0 * config.motion.jump)
    best = int(tie[np.argmax(place[tie])])
    members = idx[ptr[best] : ptr[best + 1]]
    weights = place[members]
    position = (
        weights @ route.positions[members] / weights.sum()
        if weights.sum() > 0
        else route.positions[best]
    )
    confidence = float(np.clip(state.on_map * mass[best], 0.0, 1.0))
    velocity = float(np.asarray(config.motion.velocities) @ belief.sum(axis=1))
    listed: list[tuple[int, float]] = []
    covered: set[int] = set()
    for row in order[: 50 * top]:  # distinct neighbourhoods, best first
        if len(listed) == top:
            break
        if int(row) not in covered:
            listed.append((int(row), float(mass[row])))
            covered.update(idx[ptr[row] : ptr[row + 1]].tolist())
    return TrackEstimate(
        confidence >= config.threshold,
        best,
        confidence,
        state.on_map,
        np.asarray(position, dtype=np.float64),
        velocity,
        state.frames,
        tuple(listed),
    )


_HEADER = struct.Struct("<4sIIIddd")  # magic, R, V, frames, on_map, hub_weight, reserved
_MAGIC = b"TRK1"


def encode_state(state: TrackState) -> bytes:
    """The state as compact bytes (float32 arrays, zlib): what a session store keeps."""
    v, n = state.belief.shape
    head = _HEADER.pack(_MAGIC, n, v, state.frames, state.on_map, state.hub_weight, 0.0)
    body = (
        np.ascontiguousarray(state.belief, np.float32).tobytes()
        + np.ascontiguousarray(state.hub, np.float32).tobytes()
    )
    return head + zlib.compress(body, 1)


def decode_state(data: bytes) -> TrackState:
    """Inverse of ``encode_state``; ValueError for bytes that are not a state."""
    if len(data) < _HEADER.size:
        raise ValueError("not a track state: too short")
    magic, n, v, frames, on, hub_weight, _ = _HEADER.unpack_from(data)
    if magic != _MAGIC:
        raise ValueError("not a track state: bad header")
    try:
        body = zlib.decompress(data[_HEADER.size :])
    except zlib.error as exc:
        raise ValueError(f"not a track state: {exc}") from exc
    if len(body) != 4 * (v * n + n):
        raise ValueError("not a track state: wrong size")
    arr = np.frombuffer(body, dtype=np.float32)
    belief = arr[: v * n].reshape(v, n).copy()
    hub = arr[v * n :].copy()
    return TrackState(belief, float(on), hub, float(hub_weight), int(frames))
