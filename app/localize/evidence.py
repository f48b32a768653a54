"""What one frame says about every reference, and how much a track should believe it.

``FrameEvidence`` is what the per-frame localize (``app.localize.pipeline``) tells the track
(``app.localize.track``): appearance scores over *all* references (not only the top k) and,
for some references, a verification count with the rule that judges it. SURF place
recognition (``recognition_evidence``): the fused appearance of every reference and the
shortlist's fundamental-matrix inliers, with the most inliers chance reaches on photos of
unknown places; another backend (``score_evidence``): its scores alone.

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
  outvote the track. Counts at or below ``null`` carry nothing.
- ``on_map``: per reference, the likelihood ratio of "on the map, here" against "off the
  map" from the verification alone: e^verified above the null, ``weak`` at or below it (an
  unverified frame is at least half as likely on the map as off it: at night half the
  frames of a mapped place are unverified, off the map all are).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from app.localize.decision import DecisionConfig
from app.localize.recognize import Evidence


@dataclass(frozen=True)
class FrameEvidence:
    """One frame's evidence over the map's R references, in map row order.

    scores: (R,) float64 appearance, higher is better; scale_floor: the scores' own noise
    (their standard deviation over the references is taken as at least this: for counts,
    square-rooted, 0.5, the Poisson noise of a square-rooted count); checked: (K,) int64 rows
    that were verified and counts: (K,) float64 their verification counts (inliers or votes);
    null_count: the most a count reaches by chance; min_count: the count from which one frame
    alone is trusted (> null_count).
    """

    scores: np.ndarray
    scale_floor: float = 0.0
    checked: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    counts: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float64))
    null_count: float = 0.0
    min_count: float = 1.0

    def __post_init__(self) -> None:
        if self.checked.shape != self.counts.shape:
            raise ValueError(
                f"checked {self.checked.shape} and counts {self.counts.shape} must align"
            )
        if self.min_count <= self.null_count:
            raise ValueError(
                f"min_count ({self.min_count}) must be above null_count ({self.null_count})"
            )

    @property
    def n(self) -> int:
        return int(self.scores.shape[0])


@dataclass(frozen=True)
class EvidenceConfig:
    """How much a frame's evidence counts (see the module docstring).

    kappa: log-likelihood per standard deviation of appearance; z_cap: where appearance
    saturates; hub_frames: frames over which a reference's mean z is followed (longer than
    the ~5 frames a robot at one reference per frame spends near one place); weak: on/off
    likelihood ratio of an unverified frame.
    """

    kappa: float = 1.0
    z_cap: float = 2.0
    hub_frames: int = 10
    weak: float = 0.5

    def __post_init__(self) -> None:
        if self.kappa <= 0 or self.z_cap <= 0:
            raise ValueError(f"kappa and z_cap must be > 0, got {self.kappa}, {self.z_cap}")
        if self.hub_frames < 1:
            raise ValueError(f"hub_frames must be >= 1, got {self.hub_frames}")
        if not 0.0 < self.weak <= 1.0:
            raise ValueError(f"weak must be in (0, 1], got {self.weak}")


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
    evidence: FrameEvidence, hub: np.ndarray | None, config: EvidenceConfig
) -> FrameLikelihood:
    """The three vectors of the module docstring; ``hub`` (R,) is the session's mean z of
    each reference over its recent frames (None: no frames yet)."""
    n = evidence.n
    z = standardise(evidence.scores, evidence.scale_floor)
    zc = z if hub is None else z - hub
    appearance = config.kappa * np.clip(zc, -config.z_cap, config.z_cap)
    verified = np.zeros(n)
    on_map = np.full(n, config.weak)
    if evidence.checked.size and n > 1:
        null, least = evidence.null_count, evidence.min_count
        gamma = np.log(n) / (least - null)
        excess = np.clip(evidence.counts - null, 0.0, 2.0 * (least - null))
        verified[evidence.checked] = gamma * excess
        full = null + 2.0 * (least - null)  # where the count saturates
        verified[evidence.checked] += np.log(np.maximum(evidence.counts, full) / full)
        strong = evidence.counts > null
        on_map[evidence.checked[strong]] = np.exp(gamma * excess[strong])
    return FrameLikelihood(appearance, verified, on_map, z)


def recognition_evidence(
    evidence: Evidence, decision: DecisionConfig | None = None
) -> FrameEvidence:
    """Evidence of SURF place recognition (``app.localize.recognize.Evidence``): appearance
    is its fused z-scores over every reference (votes, VLAD, HOG), the shortlist is verified
    by its fundamental-matrix inliers, with the decision's chance level (``null_inliers``)
    and the count one photo alone is trusted at (``trusted_inliers``, else ``min_inliers``):
    ``decision``, else the rule the frame was judged by (``Evidence.rule``: XFeat's levels are
    not SURF's)."""
    rule = decision or evidence.rule or DecisionConfig()
    return FrameEvidence(
        np.asarray(evidence.fused, dtype=np.float64),
        0.0,
        np.asarray(evidence.shortlist, dtype=np.int64),
        np.asarray(evidence.inliers, dtype=np.float64),
        null_count=float(rule.null_inliers),
        min_count=float(rule.trusted_inliers or rule.min_inliers),
    )


def track_evidence(evidence: object) -> FrameEvidence | None:
    """A localize result's ``evidence`` as a track reads it (None: the frame gave none)."""
    if evidence is None or isinstance(evidence, FrameEvidence):
        return evidence
    if isinstance(evidence, Evidence):
        return recognition_evidence(evidence)
    raise TypeError(f"no track evidence from {type(evidence).__name__}")


def score_evidence(scores: np.ndarray, higher_is_better: bool) -> FrameEvidence:
    """Evidence of a backend's scores alone (no verification): appearance only; scores
    that are not finite count as the worst finite one."""
    s = np.asarray(scores, dtype=np.float64)
    s = s if higher_is_better else -s
    finite = np.isfinite(s)
    if not finite.all():
        s = np.where(finite, s, s[finite].min() if finite.any() else 0.0)
    return FrameEvidence(s)
