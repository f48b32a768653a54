"""ICP-BP backend: align salient 3D point sets with ICP, compare them with bipartite GED.

The seed paper's second method (Yasin et al., Section 3 and Algorithm 1): each photo is
represented by the salient 3D points it observes; a query's set is aligned to each
reference's set by ICP (Besl & McKay 1992, ``app.backends.icp``) and the aligned sets are
compared by the bipartite graph edit distance (Riesen & Bunke 2009, ``app.backends.bp``).
Lower is better.

What the paper fixes and what is ours (every choice is a parameter of ``IcpBpConfig``):
- salient points: the paper's Algorithm 1 (``salient="algorithm1"``: norm differences of at
  least 0.6) or, by default, a minimum-spacing thinning at the same 0.6 (``"thinning"``, the
  most observed points first); ``app.backends.salient`` says why the default differs;
- ours: set sizes are capped at ``max_points`` (None = no cap) so one query against ~240
  references stays well under a second. The cap keeps the points of lowest rank in one random
  permutation of the map's points drawn once per map (``seed``), so two photos that share
  points keep shared points, as a MinHash sample does, instead of two unrelated subsets;
- ours: the deletion / insertion cost ``tau`` (the paper gives none);
- a set of fewer than ``min_points`` points cannot be aligned (a rigid fit needs three): such
  a reference is scored worse than any real comparison (``uncomparable_score``) instead of
  by its deletions alone, which let an empty set beat a real reference;
- uploaded photos have no observed points: they are lifted to the map's points by their SURF
  descriptors (``app.backends.icp_upload``), which also judges whether the answer can be told;
- exact ties (neighbouring photos often keep the same capped set) are broken by the overlap of
  the uncapped salient sets, with a weight far below any real cost difference.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from app.backends.bp import bp_distance
from app.backends.icp import IcpConfig, icp
from app.backends.refusal import Judged, read_limits
from app.backends.salient import DEFAULT_SPACING, algorithm1, thin_points
from app.errors import BackendUnavailable, NotFound
from app.maps.model import ReferenceMap

TIE_WEIGHT = 1e-6
SALIENT_METHODS = ("thinning", "algorithm1")


@dataclass(frozen=True)
class IcpBpConfig:
    """Parameters of ICP-BP.

    spacing: the salient threshold in map units (the paper's 0.6): the minimum distance of two
    kept points (thinning) or of their norms (Algorithm 1). salient: "thinning" or
    "algorithm1". max_points: cap of a photo's set (None = no cap). min_points: the smallest
    set that can be aligned and compared. tau: BP deletion/insertion cost in map units (None =
    the spacing); the default 5 lets aligned points of the same facade area pair up even when
    the two photos kept different points of it (sparse or subsampled observations).
    lift_ratio: Lowe's ratio when matching an uploaded photo's descriptors to map points.
    distinct_ratio: the stricter ratio of the matches that count as distinctive evidence
    (refusal, ``app.backends.icp_upload``).
    lift_radius_px: a reference's point counts as detected when one of its keypoints lies
    this close to the point's observation (the map's point-descriptor radius).
    icp: the ICP settings; pairs farther than twice the spacing do not pull the alignment.
    seed: of the per-map permutation that decides which points a capped set keeps.
    """

    spacing: float = DEFAULT_SPACING
    salient: str = "thinning"
    max_points: int | None = 64
    min_points: int = 3
    tau: float | None = 5.0
    lift_ratio: float = 0.9
    distinct_ratio: float = 0.7
    lift_radius_px: float = 3.0
    seed: int = 0
    icp: IcpConfig = field(
        default_factory=lambda: IcpConfig(
            max_iterations=15, tolerance=1e-4, max_pair_distance=2 * DEFAULT_SPACING
        )
    )

    def __post_init__(self) -> None:
        if not self.spacing > 0:
            raise ValueError(f"spacing must be > 0 map units, got {self.spacing}")
        if self.salient not in SALIENT_METHODS:
            raise ValueError(f"salient must be one of {SALIENT_METHODS}, got {self.salient!r}")
        if self.min_points < 3:
            raise ValueError(f"min_points must be >= 3 (a rigid fit), got {self.min_points}")
        if self.max_points is not None and self.max_points < self.min_points:
            raise ValueError(
                f"max_points must be None or >= min_points ({self.min_points}), "
                f"got {self.max_points}"
            )
        if self.tau is not None and not self.tau > 0:
            raise ValueError(f"tau must be > 0 or None, got {self.tau}")
        if not self.lift_radius_px > 0:
            raise ValueError(f"lift_radius_px must be > 0 pixels, got {self.lift_radius_px}")
        if not 0.0 < self.lift_ratio <= 1.0:
            raise ValueError(f"lift_ratio must be in (0, 1], got {self.lift_ratio}")
        if not 0.0 < self.distinct_ratio <= 1.0:
            raise ValueError(f"distinct_ratio must be in (0, 1], got {self.distinct_ratio}")

    @property
    def deletion_cost(self) -> float:
        return self.spacing if self.tau is None else self.tau


def require_points(ref_map: ReferenceMap) -> np.ndarray:
    """(P, 3) the map's 3D points; BackendUnavailable (HTTP 422) when it has none."""
    points = ref_map.points3d
    if points is None or len(points) == 0:
        raise BackendUnavailable(
            f"map {ref_map.name!r} has no 3D points, so icp_bp cannot run on it; build the "
            "map from a source with SfM points (COLMAP, Bundler, .mat or the synthetic "
            "scene) or use the surf or emd backend"
        )
    return np.asarray(points)


def salient_mask(points: np.ndarray, counts: np.ndarray, cfg: IcpBpConfig) -> np.ndarray:
    """(P,) bool the map's salient points by ``cfg.salient`` (observation counts: priority)."""
    mask = np.zeros(len(points), dtype=bool)
    if cfg.salient == "algorithm1":
        mask[algorithm1(points, cfg.spacing)] = True
    else:
        mask[thin_points(points, cfg.spacing, priority=counts)] = True
    return mask


@dataclass(frozen=True)
class PointSets:
    """The references' sets: points (m_r, 3) float64 each (capped), their KD-trees (None for
    a set too small to align), and the uncapped salient point indices (k_r,) int64 sorted,
    for breaking exact ties."""

    points: list[np.ndarray]
    trees: list[cKDTree | None]
    full: list[np.ndarray]

    @property
    def largest(self) -> int:
        return max((len(p) for p in self.points), default=0)


def _tie_break(query_full: np.ndarray, ref_full: np.ndarray, tau: float) -> float:
    """A cost below any real difference, TIE_WEIGHT * tau * |A xor B| / (|A| + |B|) of the
    uncapped salient sets: neighbouring photos often keep the same capped set (distance 0),
    and then the one sharing more of all its salient points ranks first."""
    total = len(query_full) + len(ref_full)
    if total == 0:
        return 0.0
    shared = len(np.intersect1d(query_full, ref_full, assume_unique=True))
    return TIE_WEIGHT * tau * (total - 2 * shared) / total


def uncomparable_score(n_query: int, sets: PointSets, tau: float) -> float:
    """The score of a pair that cannot be compared: one deletion above the largest distance
    any real comparison of this query can reach, tau * (n + largest reference set)."""
    return tau * (n_query + sets.largest + 1)


class IcpBpScorer:
    """Prepared salient point sets of a map's references.

    reference_ids: (R,) int64. Each reference r has a set (m_r, 3) float64 and its KD-tree.
    """

    higher_is_better = False

    def __init__(self, ref_map: ReferenceMap, reference_ids: np.ndarray | None, cfg: IcpBpConfig):
        from app.backends.icp_upload import Uploads

        points = require_points(ref_map)
        self.ref_map = ref_map
        self.config = cfg
        self.points = np.asarray(points, dtype=np.float64)
        all_ids = np.asarray(ref_map.image_ids, dtype=np.int64)
        if reference_ids is None:
            rows = np.arange(len(all_ids))
        else:
            rows = np.sort(np.asarray(ref_map.row_of(np.asarray(reference_ids, np.int64))))
        self.reference_ids = all_ids[rows]

        observed = [np.asarray(ref_map.observed_points(int(i)), np.int64) for i in all_ids]
        n_points = len(self.points)
        flat = np.concatenate(observed) if observed else np.zeros(0, np.int64)
        counts = np.bincount(flat, minlength=n_points)[:n_points]
        self.salient = salient_mask(self.points, counts, cfg)
        self.rank = np.random.default_rng(cfg.seed).permutation(n_points)
        self._observed = {int(i): obs for i, obs in zip(all_ids, observed, strict=True)}
        self.ref_sets = self.point_sets([self._observed[int(i)] for i in self.reference_ids])
        self.limits = read_limits(getattr(ref_map, "meta", None), "icp_bp")
        self.uploads = Uploads(self)
        self.rules = self.uploads.rules

    def salient_of(self, point_indices: np.ndarray) -> np.ndarray:
        """(k,) int64 sorted unique salient points among the given point indices."""
        idx = np.unique(np.asarray(point_indices, dtype=np.int64))
        idx = idx[(idx >= 0) & (idx < len(self.points))]
        return idx[self.salient[idx]]

    def cap(self, idx: np.ndarray) -> np.ndarray:
        """(<= max_points,) the points of lowest rank among ``idx`` (module docstring)."""
        cap = self.config.max_points
        if cap is not None and len(idx) > cap:
            idx = idx[np.argsort(self.rank[idx], kind="stable")[:cap]]
        return idx

    def point_sets(self, members: list[np.ndarray]) -> PointSets:
        """Capped salient sets (and KD-trees) of the given point memberships."""
        full = [self.salient_of(m) for m in members]
        pts = [self.points[self.cap(f)] for f in full]
        trees = [cKDTree(p) if len(p) >= self.config.min_points else None for p in pts]
        return PointSets(pts, trees, full)

    def score_points(
        self, query: np.ndarray, query_full: np.ndarray, sets: PointSets | None = None
    ) -> np.ndarray:
        """(R,) float64 ICP-BP distances of a query set (n, 3) to every reference's set.

        query_full: (k,) int64 sorted uncapped salient indices of the query (ties only). A
        pair with a set below ``min_points`` gets ``uncomparable_score``.
        """
        q = np.asarray(query, dtype=np.float64).reshape(-1, 3)
        refs = self.ref_sets if sets is None else sets
        cfg = self.config
        tau = cfg.deletion_cost
        worst = uncomparable_score(len(q), refs, tau)
        out = np.full(len(refs.points), worst, dtype=np.float64)
        if len(q) < cfg.min_points:
            return out
        for r, (pts, tree, full) in enumerate(zip(refs.points, refs.trees, refs.full, strict=True)):
            if tree is None:
                continue
            aligned = icp(q, tree, cfg.icp).aligned
            out[r] = bp_distance(aligned, pts, tau).distance + _tie_break(query_full, full, tau)
        return out

    def query_set(self, members: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(capped points (n, 3), uncapped salient indices (k,)) of a query's point indices."""
        full = self.salient_of(members)
        return self.points[self.cap(full)], full

    def score_map_image(self, image_id: int) -> np.ndarray:
        """(R,) float64 distances of a photo of the map, from the salient points it observes."""
        obs = self._observed.get(int(image_id))
        if obs is None:
            raise NotFound(f"image {image_id} is not in map {self.ref_map.name!r}")
        return self.score_points(*self.query_set(obs))

    def score_image(self, gray: np.ndarray) -> np.ndarray:
        """(R,) float64 distances of an uploaded photo lifted to the map's 3D points."""
        return self.uploads.judge_image(gray).scores

    def judge_image(self, gray: np.ndarray) -> Judged:
        """Scores of an uploaded photo and the verdict of ICP-BP's refusal rules on them."""
        return self.uploads.judge_image(gray)

    def judge_map_image(self, image_id: int, exclude: int | None = None) -> Judged:
        """The same for a photo of the map, lifted from its stored SURF descriptors; the
        reference ``exclude`` (leave-one-out) scores +inf and is left out of the evidence."""
        return self.uploads.judge_map_image(image_id, exclude)


class IcpBpBackend:
    """ICP alignment plus bipartite GED on salient 3D points (the paper's ICP-BP column)."""

    name = "icp_bp"
    higher_is_better = False
    fixed_rule: str | None = None  # its bounds are calibrated (``app.backends.icp_upload``)

    def __init__(self, config: IcpBpConfig | None = None) -> None:
        self.config = config or IcpBpConfig()

    def prepare(
        self, ref_map: ReferenceMap, reference_ids: np.ndarray | None = None
    ) -> IcpBpScorer:
        """Select the map's salient points and build each reference's capped salient set."""
        return IcpBpScorer(ref_map, reference_ids, self.config)
