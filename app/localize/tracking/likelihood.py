"""How much a robot session's track should believe one frame's evidence.

The evidence (``app.localize.evidence.Evidence``) gives appearance scores over every
reference and, for the shortlist, verification counts with the chance level they are judged
by (``null_inliers``) and the count from which one frame alone is trusted
(``trusted_inliers``).

``frame_likelihood`` turns it into three vectors over the references (all logs, natural):

- ``appearance``: where the robot is, given that it is on the map. The scores are
  standardised over the references (z), each reference's recent mean z in this session is
  subtracted (a reference that scores high on every frame, a "hub", tells nothing about
  where this frame is; Radovanovic et al. 2010 on hubness), and the result, clipped at
  +-``z_cap``, is scaled by ``kappa``: a reference two standard deviations above the frame's
  mean is e^(kappa z_cap) ~ 7 times likelier than an average one. The clip is where chance
  starts: photos of unknown places reach z 2.8-4.5 against some reference, so appearance
  alone never counts for more than that.
- ``verified``: log-likelihood ratio of each reference from its verification count n:
  gamma * clip(n - null, 0, 2 (min - null)) with gamma = ln(R) / (min - null). At the
  producer's own threshold ``min`` one frame is worth R (it overcomes a uniform prior over
  R places, which is what that threshold means for a single photo); it saturates at R^2,
  so that two well-verified look-alike places are told apart by the track, not by who got
  more inliers (on GardensPoint the wrong verified picks are places 3 frames off with as
  many inliers as the true one). Beyond saturation the likelihood only grows in proportion
  to the count (+ ln(n / n_sat)): of neighbours that all verify well, the one with twice
  the inliers is twice as likely, enough to centre the track on it, far too little to
  outvote the track. Counts at or below ``null`` carry nothing. Within the winner's place
  (the references within the evidence's ``radius`` of the answer place recognition chose),
  every reference takes the place's best value: inlier counts do not say where in a place
  the photo was taken (a reference a few metres behind sees all the query sees and often
  verifies with more; recognition's zoom step, not the count, picks the reference), so the
  track takes the place from the verification and the position within it from its motion
  and appearance. A track that followed the counts lagged a frame or two behind the
  robot, sure of itself (GardensPoint day_left -> day_right, XFeat, frames 59-60).
- ``on_map``: per reference, the likelihood ratio of "on the map, here" against "off the
  map" from the verification alone: e^verified above the null, ``weak`` at or below it:
  the probability that a frame of a mapped place does not verify there, since off the map
  a frame never does. That share depends on the light: none of the day frames of the
  development walks, 70 % of the night frames with SURF (36 % with XFeat; day_left ->
  night_right, frames 0-49). A session learns its own (``app.localize.tracking.filter``),
  starting from ``weak``, the share in the hardest condition measured (0.7), worth
  ``weak_frames`` frames: by day it soon falls (an unverified frame is then strong evidence
  of having left the map), at night it stays (a daytime rule, 0.5, made a robot on the map
  at night look lost).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.localize.evidence import Evidence


@dataclass(frozen=True)
class EvidenceConfig:
    """How much a frame's evidence counts (see the module docstring).

    kappa: log-likelihood per standard deviation of appearance; z_cap: where appearance
    saturates; hub_frames: frames over which a reference's mean z is followed (longer than
    the ~5 frames a robot at one reference per frame spends near one place); weak: on/off
    likelihood ratio of an unverified frame before the session has learnt its own, and
    weak_frames: how many frames that prior counts for.
    """

    kappa: float = 1.0
    z_cap: float = 2.0
    hub_frames: int = 10
    weak: float = 0.7
    weak_frames: float = 10.0

    def __post_init__(self) -> None:
        if self.kappa <= 0 or self.z_cap <= 0:
            raise ValueError(f"kappa and z_cap must be > 0, got {self.kappa}, {self.z_cap}")
        if self.hub_frames < 1:
            raise ValueError(f"hub_frames must be >= 1, got {self.hub_frames}")
        if not 0.0 < self.weak < 1.0:
            raise ValueError(f"weak must be in (0, 1), got {self.weak}")
        if self.weak_frames <= 0:
            raise ValueError(f"weak_frames must be > 0, got {self.weak_frames}")


@dataclass(frozen=True)
class FrameLikelihood:
    """(R,) float64 logs: appearance, verified; (R,) float64 on_map likelihood ratios;
    z: (R,) the frame's standardised scores (before the hub correction)."""

    appearance: np.ndarray
    verified: np.ndarray
    on_map: np.ndarray
    z: np.ndarray


def standardise(scores: np.ndarray, floor: float = 0.0) -> np.ndarray:
    """(R,) z-scores over the references; the spread is taken as at least ``floor``."""
    s = np.asarray(scores, dtype=np.float64)
    if s.size == 0:
        return s
    spread = max(float(s.std()), floor, 1e-12)
    return (s - s.mean()) / spread


def frame_likelihood(
    evidence: Evidence, hub: np.ndarray | None, config: EvidenceConfig, weak: float | None = None
) -> FrameLikelihood:
    """The three vectors of the module docstring; ``hub`` (R,) is the session's mean z of
    each reference over its recent frames (None: no frames yet)."""
    n = evidence.n
    z = standardise(evidence.scores, evidence.scale_floor)
    zc = z if hub is None else z - hub
    appearance = config.kappa * np.clip(zc, -config.z_cap, config.z_cap)
    verified = np.zeros(n)
    on_map = np.full(n, config.weak if weak is None else weak)
    if evidence.shortlist.size and n > 1:
        null, least = evidence.null_inliers, evidence.trusted_inliers
        counts = np.asarray(evidence.inliers, np.float64)
        gamma = np.log(n) / (least - null)
        excess = np.clip(counts - null, 0.0, 2.0 * (least - null))
        verified[evidence.shortlist] = gamma * excess
        full = null + 2.0 * (least - null)  # where the count saturates
        verified[evidence.shortlist] += np.log(np.maximum(counts, full) / full)
        strong = counts > null
        on_map[evidence.shortlist[strong]] = np.exp(gamma * excess[strong])
        place = _winner_place(evidence)
        if place.size and np.any(counts[np.isin(evidence.shortlist, place)] > null):
            verified[place] = verified[place].max()
    return FrameLikelihood(appearance, verified, on_map, z)


def _winner_place(evidence: Evidence) -> np.ndarray:
    """(P,) int64 shortlisted rows within ``radius`` of the evidence's winner (none without
    one)."""
    if evidence.winner < 0 or not evidence.shortlist.size:
        return np.zeros(0, np.int64)
    pos = np.asarray(evidence.positions, np.float64)
    d = np.linalg.norm(pos[evidence.shortlist] - pos[evidence.winner], axis=1)
    return np.asarray(evidence.shortlist[d <= evidence.radius], np.int64)
