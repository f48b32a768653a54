"""A robot's frames localized as a sequence: a Bayes filter over the map's references.

The state of a session is a hidden Markov model over "off the map" and "on the map at
reference r, moving at speed v" (Thrun et al., Probabilistic Robotics, ch. 2; the off-map
state after Xu et al., "Probabilistic appearance-invariant topometric localization with new
place awareness", RA-L 2021), kept as:

- *whether*: the probability ``on_map`` that the robot is on the map at all;
- *where*: the (velocity, reference) belief given that it is on the map, moved by the
  motion model (``app.localize.tracking.motion``) and weighted by each frame's appearance and
  verification (``app.localize.tracking.likelihood``);
- *how fast* while off the map: a speed belief of its own. A robot's pace is its own, not
  the map's: a robot that leaves the map keeps its speed, and one that comes back onto it
  (``enter`` per frame) comes back at that speed, at any reference.

Between two frames the robot leaves the map with ``leave``, and whatever share of the
where-belief the motion carries past a route's end (or across a break) walks off it; off
the map, it comes back with ``enter``. Mass that comes back lands on every reference alike:
what the where-belief followed while the robot was off the map (a look-alike place standing
still in front of it) is not carried over. Each frame then weighs the two hypotheses by how
well it is explained: on the map, by its likelihood at the references the prediction
expects (appearance and verification, relative to off the map); off the map, by 1.

Appearance says where, verification says whether: photos of unknown places favour the same
few references frame after frame (hubs, subtracted per session), so appearance alone could
make an off-map robot look like a robot standing still in front of a hub; the absent
verification counts against it (a mapped place often does not verify at night: an
unverified frame is weak evidence, ``EvidenceConfig.weak``), and so does the robot's own
speed, kept through the time it was off the map. A frame that gave no evidence (too few
features) only moves the beliefs.

The answer to a frame (``TrackEstimate``) is the reference whose neighbourhood (within
``radius`` spacings) holds the most belief: the answer most likely to lie within that
radius of the truth (the Bayes decision for an answer judged right within it), with the
confidence ``on_map`` times that mass (the model's probability that the answer is right),
``localized`` when the confidence reaches ``threshold``, and the covariance of the position
from the belief's spread over that neighbourhood (with the place's own extent as a floor).
Only past frames are used.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from app.localize.evidence import Evidence
from app.localize.tracking.likelihood import EvidenceConfig, frame_likelihood
from app.localize.tracking.motion import MotionConfig, Route, predict, velocity_transition


@dataclass(frozen=True)
class TrackConfig:
    """The filter's parameters: motion, evidence, the on/off chain and the decision.

    leave / enter: per-frame probabilities of leaving the map (elsewhere than at a route's
    end, where the motion model says how much walks off) and of coming back; threshold:
    confidence from which the track says ``localized``; radius: the neighbourhood, in
    spacings, that counts as one place (2.5: a frame a spacing or two off is the same place);
    floor_spacings: the standard deviation, in spacings, of where the robot is about the
    believed reference positions, per axis, beyond the belief's own spread (a reference is
    a photo taken somewhere in its place; half a spacing).
    """

    motion: MotionConfig = field(default_factory=MotionConfig)
    evidence: EvidenceConfig = field(default_factory=EvidenceConfig)
    leave: float = 0.02
    enter: float = 0.1
    threshold: float = 0.9
    radius: float = 2.5
    floor_spacings: float = 0.5

    def __post_init__(self) -> None:
        for name in ("leave", "enter"):
            value = getattr(self, name)
            if not 0.0 < value < 1.0:
                raise ValueError(f"{name} must be in (0, 1), got {value}")
        if not 0.0 < self.threshold <= 1.0:
            raise ValueError(f"threshold must be in (0, 1], got {self.threshold}")
        if self.radius <= 0 or self.floor_spacings < 0:
            raise ValueError(
                f"radius must be > 0 and floor_spacings >= 0, got {self.radius}, "
                f"{self.floor_spacings}"
            )


@dataclass(frozen=True)
class TrackState:
    """A session's beliefs after ``frames`` frames.

    belief: (V, R) float32 over (velocity, reference) given the robot is on the map, sums
    to 1; on_map: probability of being on the map; hub: (R,) float32 running mean z of each
    reference, hub_weight its bias correction (1 - (1 - a)^n, Kingma & Ba 2015); frames:
    frames seen; off_speed: (V,) float32 the speed belief given the robot is off the map,
    sums to 1 (None: uniform); unverified: (a, b) the session's pseudo-counts of frames of
    its believed place that did not / did verify (None: the config's prior), whose mean is
    the on/off ratio of an unverified frame.
    """

    belief: np.ndarray
    on_map: float
    hub: np.ndarray
    hub_weight: float
    frames: int
    off_speed: np.ndarray | None = None
    unverified: tuple[float, float] | None = None

    @property
    def n_refs(self) -> int:
        return int(self.belief.shape[1])

    @property
    def nbytes(self) -> int:
        off = 0 if self.off_speed is None else self.off_speed.nbytes
        return int(self.belief.nbytes + self.hub.nbytes + off)

    def unverified_counts(self, config: EvidenceConfig) -> tuple[float, float]:
        """(a, b): pseudo-counts of unverified / verified frames at the believed place."""
        if self.unverified is not None and min(self.unverified) > 0:
            return float(self.unverified[0]), float(self.unverified[1])
        return config.weak * config.weak_frames, (1.0 - config.weak) * config.weak_frames

    def speed_off_map(self) -> np.ndarray:
        """(V,) float64 the speed belief off the map (uniform when none is kept)."""
        v = self.belief.shape[0]
        if self.off_speed is None or self.off_speed.shape != (v,) or self.off_speed.sum() <= 0:
            return np.full(v, 1.0 / max(1, v))
        return self.off_speed.astype(np.float64) / float(self.off_speed.sum())


@dataclass(frozen=True)
class TrackEstimate:
    """The track's answer: row of the reference, its confidence, the belief's position.

    position: (3,) float64 belief-weighted mean position of the row's neighbourhood;
    covariance: (3, 3) float64 of that position (map units squared): the belief's spread
    over the neighbourhood plus the floor; velocity: the belief's mean speed, references
    per frame; top: ((row, probability), ...) the best places, best first: disjoint
    neighbourhoods, each with the probability that the robot is in it (on the map and
    there; they sum to at most ``on_map``).
    """

    localized: bool
    row: int
    confidence: float
    on_map: float
    position: np.ndarray
    velocity: float
    frames: int
    top: tuple[tuple[int, float], ...]
    covariance: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))


def initial_state(n_refs: int, config: TrackConfig) -> TrackState:
    """Before the first frame: every (velocity, reference) alike, on the map or not alike."""
    v = len(config.motion.velocities)
    belief = np.full((v, n_refs), 1.0 / max(1, v * n_refs), dtype=np.float32)
    speed = np.full(v, 1.0 / max(1, v), dtype=np.float32)
    return TrackState(belief, 0.5, np.zeros(n_refs, np.float32), 0.0, 0, speed)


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
    off_speed = state.speed_off_map()
    if state.frames:
        belief, on, off_speed = _transition(route, belief, on, off_speed, config, odometry)
    hub, hub_weight = state.hub, state.hub_weight
    ua, ub = state.unverified_counts(config.evidence)
    if evidence is not None and n:
        alpha = 1.0 / config.evidence.hub_frames
        mean_z = hub / hub_weight if hub_weight > 0 else None
        lik = frame_likelihood(evidence, mean_z, config.evidence, ua / (ua + ub))
        place = belief.sum(axis=0)
        # did the place the track expected verify? counted as much as the track was sure
        # of being there, to learn how often a frame of this session's places does not
        sure, verified = _expected_place_verified(route, place, on, evidence, config)
        ua, ub = ua + sure * (not verified), ub + sure * verified
        log_w = lik.appearance + lik.verified
        w = np.exp(log_w - log_w.max())
        # whether: the frame's likelihood on the map, at the places the prediction expects,
        # relative to off it: verification there, and how much better the expected place
        # looks than an average one
        e = np.exp(lik.appearance - lik.appearance.max())
        ratio = float(place @ lik.on_map) * float(place @ e) / float(e.mean())
        on = on * ratio / (on * ratio + (1.0 - on))
        belief = belief * w[None, :]
        belief /= belief.sum()
        hub = ((1.0 - alpha) * hub + alpha * lik.z).astype(np.float32)
        hub_weight = 1.0 - (1.0 - alpha) * (1.0 - hub_weight)
    new = TrackState(
        belief.astype(np.float32), float(on), hub, hub_weight, state.frames + 1,
        off_speed.astype(np.float32), (ua, ub),
    )  # fmt: skip
    return new, estimate(route, new, config)


def _expected_place_verified(
    route: Route, place: np.ndarray, on: float, evidence: Evidence, config: TrackConfig
) -> tuple[float, bool]:
    """(how sure the prediction is of one place: on_map times its mass; whether a reference
    within ``radius`` of it verified at the count one frame alone is trusted at)."""
    win = route.within(config.radius)
    mass = win @ place
    best = int(np.argmax(mass))
    near = win.indices[win.indptr[best] : win.indptr[best + 1]]
    strong = evidence.shortlist[evidence.inliers >= evidence.trusted_inliers]
    return float(on * mass[best]), bool(np.isin(strong, near).any())


def _transition(
    route: Route,
    belief: np.ndarray,
    on: float,
    off_speed: np.ndarray,
    config: TrackConfig,
    odometry: np.ndarray | None,
) -> tuple[np.ndarray, float, np.ndarray]:
    """The prediction step of the HMM (module docstring): (belief given on the map, on_map,
    speed belief given off the map) one frame later."""
    if route.n == 0:  # a map with no references: nothing to move, nowhere to arrive
        return belief, on, off_speed
    m = config.motion
    speeds = velocity_transition(len(m.velocities), m.velocity_change).T
    on_speed = belief.sum(axis=1)
    moved, kept = predict(route, belief, m, odometry)
    stay = on * kept * (1.0 - config.leave)  # on the map, and on it still
    gone = on - stay  # walked off a route's end, or left
    back = (1.0 - on) * config.enter  # off the map, and back on it
    off_next = speeds @ off_speed
    on_next = stay + back
    if on_next > 0.0:
        arrive = np.outer(off_next, np.full(route.n, 1.0 / route.n))
        belief = (stay * moved + back * arrive) / on_next
    else:
        belief = moved
    off_mass = (1.0 - on) - back + gone
    if off_mass > 0.0:
        off_next = ((1.0 - on - back) * off_next + gone * (speeds @ on_speed)) / off_mass
    return belief, float(min(1.0, max(0.0, on_next))), off_next / off_next.sum()


def estimate(route: Route, state: TrackState, config: TrackConfig, top: int = 3) -> TrackEstimate:
    """The answer a state gives (module docstring); ``top`` neighbourhoods listed."""
    belief = state.belief.astype(np.float64)
    place = belief.sum(axis=0)
    if place.size == 0:
        return TrackEstimate(
            False, -1, 0.0, state.on_map, np.zeros(3), 0.0, state.frames, (), np.zeros((3, 3))
        )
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
    total = float(weights.sum())
    if total > 0:
        position = weights @ route.positions[members] / total
        d = route.positions[members] - position
        spread = (weights[:, None] * d).T @ d / total
    else:
        position, spread = route.positions[best], np.zeros((3, 3))
    # the answer names the reference of that place nearest the believed position (the
    # place's centre of mass), and its confidence is the belief within ``radius`` of it
    row = best
    floor = (config.floor_spacings * route.spacing) ** 2
    covariance = spread + floor * np.eye(3)
    confidence = float(np.clip(state.on_map * mass[row], 0.0, 1.0))
    velocity = float(np.asarray(config.motion.velocities) @ belief.sum(axis=1))
    listed: list[tuple[int, float]] = []
    covered = np.zeros(place.size, bool)
    for r in order[: 50 * top]:  # disjoint neighbourhoods, best first
        if len(listed) == top:
            break
        if not covered[r]:
            near = idx[ptr[r] : ptr[r + 1]]
            fresh = near[~covered[near]]
            listed.append((int(r), float(state.on_map * place[fresh].sum())))
            covered[near] = True
    return TrackEstimate(
        confidence >= config.threshold,
        row,
        confidence,
        state.on_map,
        np.asarray(position, dtype=np.float64),
        velocity,
        state.frames,
        tuple(listed),
        np.asarray(covariance, dtype=np.float64),
    )
