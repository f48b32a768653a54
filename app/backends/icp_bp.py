"""ICP-BP backend: align salient 3D point sets with ICP, compare them with bipartite GED.

The seed paper's second method (Yasin et al., Section 3 and Algorithm 1): each photo is
represented by the salient 3D points it observes; a query's set is aligned to each
reference's set by ICP (Besl & McKay 1992, ``app.backends.icp``) and the aligned sets are
compared by the bipartite graph edit distance (Riesen & Bunke 2009, ``app.backends.bp``).
Lower is better.

Choices made here (the paper does not fix them):
- salient points: minimum-spacing thinning of the map's points (``app.backends.salient``),
  the most observed points first;
- set sizes are capped at ``max_points`` so one query against ~240 references stays well under
  a second. The cap keeps the points of lowest rank in one random permutation of the map's
  points drawn once per map (seeded), so two photos that share points keep shared points, as
  a MinHash sample does, instead of two unrelated random subsets;
- an uploaded photo has no observed points, so it is lifted: its SURF descriptors are matched
  (nearest neighbour + Lowe's ratio test) to the map points' mean descriptors and the matched
  points stand for its observed set; it is compared with the references' keypoint-detected
  points (observations with one of the photo's keypoints within ``lift_radius_px``), the same
  kind of set, built on the first upload;
- exact ties (neighbouring photos often keep the same capped set) are broken by the overlap of
  the uncapped salient sets, with a weight far below any real cost difference.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from app.backends.bp import bp_distance
from app.backends.icp import IcpConfig, icp
from app.backends.salient import DEFAULT_SPACING, thin_points
from app.errors import BackendUnavailable, NoFeaturesError, NotFound
from app.maps.model import ReferenceMap

TIE_WEIGHT = 1e-6


@dataclass(frozen=True)
class IcpBpConfig:
    """Parameters of ICP-BP.

    spacing: salient-point spacing in map units (the paper's 0.6). max_points: cap of a
    photo's set. tau: BP deletion/insertion cost in map units (None = the spacing); the
    default 5 lets aligned points of the same facade area pair up even when the two photos
    kept different points of it (sparse or subsampled observations).
    lift_ratio: Lowe's ratio when matching an uploaded photo's descriptors to map points.
    lift_radius_px: a reference's point counts as detected when one of its keypoints lies
    this close to the point's observation (the map's point-descriptor radius).
    icp: the ICP settings; pairs farther than twice the spacing do not pull the alignment.
    seed: of the per-map permutation that decides which points a capped set keeps.
    """

    spacing: float = DEFAULT_SPACING
    max_points: int = 64
    tau: float | None = 5.0
    lift_ratio: float = 0.9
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
        if self.max_points < 3:
            raise ValueError(f"max_points must be >= 3, got {self.max_points}")
        if self.tau is not None and not self.tau > 0:
            raise ValueError(f"tau must be > 0 or None, got {self.tau}")
        if not self.lift_radius_px > 0:
            raise ValueError(f"lift_radius_px must be > 0 pixels, got {self.lift_radius_px}")
        if not 0.0 < self.lift_ratio <= 1.0:
            raise ValueError(f"lift_ratio must be in (0, 1], got {self.lift_ratio}")

    @property
    def deletion_cost(self) -> float:
        return self.spacing if self.tau is None else self.tau


def _set_distance(
    query: np.ndarray, ref: np.ndarray, tree: cKDTree | None, cfg: IcpBpConfig
) -> float:
    """BP distance of query (n, 3) to ref (m, 3) after aligning query to ref by ICP."""
    tau = cfg.deletion_cost
    if len(query) == 0 or len(ref) == 0:
        return tau * (len(query) + len(ref))
    aligned = query
    if len(query) >= 3 and tree is not None and len(ref) >= 3:
        aligned = icp(query, tree, cfg.icp).aligned
    return bp_distance(aligned, ref, tau).distance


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


@dataclass(frozen=True)
class PointSets:
    """The references' sets: points (m_r, 3) float64 each (capped), their KD-trees, and the
    uncapped salient point indices (k_r,) int64 sorted, for breaking exact ties."""

    points: list[np.ndarray]
    trees: list[cKDTree | None]
    full: list[np.ndarray]


def _tie_break(query_full: np.ndarray, ref_full: np.ndarray, tau: float) -> float:
    """A cost below any real difference, TIE_WEIGHT * tau * |A xor B| / (|A| + |B|) of the
    uncapped salient sets: neighbouring photos often keep the same capped set (distance 0),
    and then the one sharing more of all its salient points ranks first."""
    total = len(query_full) + len(ref_full)
    if total == 0:
        return 0.0
    shared = len(np.intersect1d(query_full, ref_full, assume_unique=True))
    return TIE_WEIGHT * tau * (total - 2 * shared) / total


class IcpBpScorer:
    """Prepared salient point sets of a map's references.

    reference_ids: (R,) int64. Each reference r has a set (m_r, 3) float64 and its KD-tree.
    """

    higher_is_better = False

    def __init__(self, ref_map: ReferenceMap, reference_ids: np.ndarray | None, cfg: IcpBpConfig):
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
        self.salient = np.zeros(n_points, dtype=bool)
        self.salient[thin_points(self.points, cfg.spacing, priority=counts)] = True
        self.rank = np.random.default_rng(cfg.seed).permutation(n_points)
        self._observed = {int(i): obs for i, obs in zip(all_ids, observed, strict=True)}
        self.ref_sets = self._point_sets([self._observed[int(i)] for i in self.reference_ids])
        # (FAISS index over the usable point descriptors, their point indices), on first upload
        self._point_index: tuple[Any, np.ndarray] | None = None
        self._upload_sets: PointSets | None = None

    def salient_of(self, point_indices: np.ndarray) -> np.ndarray:
        """(k,) int64 sorted unique salient points among the given point indices."""
        idx = np.unique(np.asarray(point_indices, dtype=np.int64))
        idx = idx[(idx >= 0) & (idx < len(self.points))]
        return idx[self.salient[idx]]

    def cap(self, idx: np.ndarray) -> np.ndarray:
        """(<= max_points,) the points of lowest rank among ``idx`` (module docstring)."""
        if len(idx) > self.config.max_points:
            idx = idx[np.argsort(self.rank[idx], kind="stable")[: self.config.max_points]]
        return idx

    def _point_sets(self, members: list[np.ndarray]) -> PointSets:
        full = [self.salient_of(m) for m in members]
        pts = [self.points[self.cap(f)] for f in full]
        trees = [cKDTree(p) if len(p) >= 3 else None for p in pts]
        return PointSets(pts, trees, full)

    def score_points(
        self, query: np.ndarray, query_full: np.ndarray, sets: PointSets | None = None
    ) -> np.ndarray:
        """(R,) float64 ICP-BP distances of a query set (n, 3) to every reference's set.

        query_full: (k,) int64 sorted uncapped salient indices of the query (ties only).
        """
        q = np.asarray(query, dtype=np.float64).reshape(-1, 3)
        refs = self.ref_sets if sets is None else sets
        tau = self.config.deletion_cost
        return np.array(
            [
                _set_distance(q, pts, tree, self.config) + _tie_break(query_full, full, tau)
                for pts, tree, full in zip(refs.points, refs.trees, refs.full, strict=True)
            ],
            dtype=np.float64,
        )

    def score_map_image(self, image_id: int) -> np.ndarray:
        """(R,) float64 distances of a photo of the map, from the salient points it observes."""
        obs = self._observed.get(int(image_id))
        if obs is None:
            raise NotFound(f"image {image_id} is not in map {self.ref_map.name!r}")
        full = self.salient_of(obs)
        return self.score_points(self.points[self.cap(full)], full)

    def lift(self, gray: np.ndarray) -> np.ndarray:
        """(k,) int64 map points matched by an uploaded (H, W) uint8 photo's SURF descriptors."""
        # Imported here: the SURF extractor is only needed for uploaded photos.
        import faiss

        from app.features import detect_and_describe, to_gray

        point_desc = self.ref_map.point_descriptors
        if point_desc is None or len(point_desc) != len(self.points):
            raise BackendUnavailable(
                f"map {self.ref_map.name!r} has no descriptors for its 3D points, so an uploaded "
                "photo cannot be lifted to them; rebuild the map (`python -m app map rebuild`)"
            )
        if self._point_index is None:
            desc = np.asarray(point_desc, dtype=np.float32)
            usable = np.flatnonzero(np.isfinite(desc).all(axis=1))  # NaN: seen by no keypoint
            index = faiss.IndexFlatL2(desc.shape[1])
            index.add(np.ascontiguousarray(desc[usable]))
            self._point_index = (index, usable)
        features = detect_and_describe(to_gray(gray), self.ref_map.config)
        desc = np.ascontiguousarray(features.descriptors, dtype=np.float32)
        if len(desc) == 0:
            raise NoFeaturesError(
                "the photo gave no SURF features to match against the map's 3D points; "
                "try a sharper or better-lit photo"
            )
        index, usable = self._point_index
        if index.ntotal == 0:
            return np.zeros(0, dtype=np.int64)
        dist, ids = index.search(desc, 2)
        ratio2 = self.config.lift_ratio**2  # squared distances
        ok = (ids[:, 0] >= 0) & ((ids[:, 1] < 0) | (dist[:, 0] < ratio2 * dist[:, 1]))
        return np.unique(usable[ids[ok, 0]]).astype(np.int64)

    def _detected(self, image_id: int) -> np.ndarray:
        """(k,) int64 points a map photo observes at one of its own keypoints (what a lifted
        photo can match); the observed points when the map has no per-observation pixels."""
        observations = getattr(self.ref_map, "observations", None)
        if observations is None:
            return self._observed[int(image_id)]
        point_idx, xy = observations(int(image_id))
        kp_xy = np.asarray(self.ref_map.features(int(image_id)).xy, dtype=np.float64)
        if len(point_idx) == 0 or len(kp_xy) == 0:
            return np.zeros(0, dtype=np.int64)
        dist, _ = cKDTree(kp_xy).query(xy, k=1, distance_upper_bound=self.config.lift_radius_px)
        return np.asarray(point_idx, np.int64)[np.isfinite(dist)]

    def _upload_references(self) -> PointSets:
        """Reference sets for uploaded photos, built on the first upload.

        A lifted photo holds only points matched by its keypoints, a small part of what it
        observes; comparing it with the references' full observed sets would compare a sample
        with a whole. So uploads are scored against the references' keypoint-detected points,
        the same kind of set.
        """
        if self._upload_sets is None:
            self._upload_sets = self._point_sets(
                [self._detected(int(i)) for i in self.reference_ids]
            )
        return self._upload_sets

    def score_image(self, gray: np.ndarray) -> np.ndarray:
        """(R,) float64 distances of an uploaded photo lifted to the map's 3D points."""
        matched = self.lift(gray)
        if len(matched) < 3:
            raise NoFeaturesError(
                f"only {len(matched)} of the photo's SURF features matched the map's 3D points, "
                "too few for icp_bp; try the surf backend or a photo of the mapped area"
            )
        full = self.salient_of(matched)
        if len(full) < 3:  # too few salient among the matches: use the matches themselves
            full = np.unique(matched)
        return self.score_points(self.points[self.cap(full)], full, self._upload_references())


class IcpBpBackend:
    """ICP alignment plus bipartite GED on salient 3D points (the paper's ICP-BP column)."""

    name = "icp_bp"
    higher_is_better = False

    def __init__(self, config: IcpBpConfig | None = None) -> None:
        self.config = config or IcpBpConfig()

    def prepare(
        self, ref_map: ReferenceMap, reference_ids: np.ndarray | None = None
    ) -> IcpBpScorer:
        """Thin the map's points and build each reference's capped salient set."""
        return IcpBpScorer(ref_map, reference_ids, self.config)
