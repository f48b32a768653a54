"""SURF matching by FAISS voting: the paper's way of finding the closest reference photo.

Yasin et al. count, for a query and each reference photo, the SURF matches between the two
that survive the ratio test, and take the reference with the most matches as the closest one.
Matching the query against every reference one by one costs one search per reference; here one
FAISS k-nearest-neighbour search of the query's descriptors over all reference descriptors
gives, for each query descriptor, its nearest reference descriptors, which are grouped by the
reference photo that owns them. Within each reference, the nearest (d1) and second nearest
(d2) hit make the ratio test ``d1 < ratio * d2`` (Lowe 2004; distances, not squared); a
reference with a single hit among the k neighbours has its second distance bounded from below
by the k-th distance of that descriptor, which only makes the test stricter. Each query
descriptor casts at most one vote per reference; a reference's score is its vote count.

It refuses a query with fewer than ``min_features`` SURF features, or whose best reference
has fewer than ``min_matches`` votes: fixed bounds (the service's ``VPR_MIN_FEATURES`` and
``VPR_MIN_MATCHES`` defaults), not calibrated on the map.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import faiss
import numpy as np

from app.backends.refusal import Judged, Rule, Verdict
from app.describe.extract import describe_upload
from app.features import Features, SurfConfig, to_gray
from app.maps.model import ReferenceMap

# Above this many descriptors a subset index is approximate (IVF), below it exact.
_EXACT_MAX = 60_000

# The service's defaults (VPR_MIN_MATCHES, VPR_MIN_FEATURES). Below 12 ratio-test matches,
# matches between unrelated photos of a textured scene are common enough to mislead.
MIN_MATCHES = 12
MIN_FEATURES = 20


@dataclass(frozen=True)
class SurfMatchConfig:
    """Parameters of the voting.

    ratio: Lowe's ratio on distances (0 < ratio < 1); knn: neighbours per query descriptor
    (>= 2; larger lets more references see a genuine second hit, at a search cost);
    max_query_descriptors: search only the query's strongest N descriptors (features come
    strongest first; None searches all); min_matches, min_features: the refusal's bounds
    (module docstring).
    Ratio measured on the small scene (odd queries vs even references): ratio 0.7 gives every
    query its neighbour first with >= 80 votes, while unrelated pictures (blobs, noise) get
    <= 3 votes against any reference; ratio 0.8 and knn 32 let those reach ~20. knn and the
    cap: on the paper map the best reference is a neighbour as often for every knn from 4
    to 16 and every cap from 300 to 1000, so the small ones are taken, for the shortest
    search (docs/design-figures.md, "SURF voting").
    """

    ratio: float = 0.7
    knn: int = 8
    max_query_descriptors: int | None = 400
    min_matches: int = MIN_MATCHES
    min_features: int = MIN_FEATURES

    def __post_init__(self) -> None:
        if not 0.0 < self.ratio < 1.0:
            raise ValueError(f"ratio must be in (0, 1), got {self.ratio}")
        if self.knn < 2:
            raise ValueError(f"knn must be >= 2, got {self.knn}")
        cap = self.max_query_descriptors
        if cap is not None and (isinstance(cap, bool) or not isinstance(cap, int) or cap < 1):
            raise ValueError(f"max_query_descriptors must be None or an integer >= 1, got {cap!r}")
        for name in ("min_matches", "min_features"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")


def ratio_votes(dist: np.ndarray, owner: np.ndarray, n_refs: int, ratio: float) -> np.ndarray:
    """Votes per reference from a k-NN result grouped by owning reference.

    dist: (Q, k) float32 squared L2, each row ascending; owner: (Q, k) int64 reference index
    in 0..n_refs-1 of each neighbour, -1 for none or a descriptor outside the references.
    Returns (n_refs,) int64: for each reference, the number of query descriptors whose nearest
    hit in that reference passes the ratio test against the second hit in that reference (or
    against the row's k-th distance when the reference has a single hit).
    """
    q, k = owner.shape
    votes = np.zeros(n_refs, dtype=np.int64)
    if q == 0 or k == 0:
        return votes
    rows = np.repeat(np.arange(q, dtype=np.int64), k)
    own = owner.reshape(-1)
    d = dist.reshape(-1).astype(np.float64)
    valid = own >= 0
    rows, own, d = rows[valid], own[valid], d[valid]
    key = rows * n_refs + own  # row-major order keeps each row's hits ascending by distance
    uniq, first = np.unique(key, return_index=True)
    d1 = d[first]
    rest = np.ones(key.size, dtype=bool)
    rest[first] = False
    key2, d_rest = key[rest], d[rest]
    uniq2, second = np.unique(key2, return_index=True)
    # Bound for references with a single hit: the row's k-th distance (rows are ascending;
    # a missing neighbour has FAISS's huge sentinel distance: then no second hit exists).
    last = dist[:, -1].astype(np.float64)
    d2 = last[uniq // n_refs]
    pos = np.searchsorted(uniq, uniq2)
    d2[pos] = d_rest[second]
    ok = d1 < (ratio * ratio) * d2  # squared distances: d1 < r d2  <=>  d1^2 < r^2 d2^2
    np.add.at(votes, (uniq[ok] % n_refs), 1)
    return votes


def _subset_index(descriptors: np.ndarray) -> faiss.Index:
    """FAISS index over (N, D) float32 descriptors: exact when small, IVF when large."""
    n, dim = descriptors.shape
    if n <= _EXACT_MAX:
        flat = faiss.IndexFlatL2(dim)
        flat.add(descriptors)
        return flat
    nlist = int(min(4096, max(64, 2 * np.sqrt(n))))
    quantizer = faiss.IndexFlatL2(dim)
    ivf = faiss.IndexIVFFlat(quantizer, dim, nlist)
    ivf.cp.niter = 10  # k-means iterations: enough for a coarse quantizer
    ivf.cp.seed = 0
    ivf.own_fields = True
    quantizer.this.disown()  # type: ignore[attr-defined]
    rng = np.random.default_rng(0)
    ivf.train(descriptors[np.sort(rng.choice(n, size=min(n, 40 * nlist), replace=False))])
    ivf.nprobe = 12
    ivf.add(descriptors)
    return ivf


class SurfScorer:
    """Scores (votes) of queries against a fixed set of references of one map."""

    higher_is_better = True
    rules: tuple[Rule, ...] = ()  # its bounds are fixed, not calibrated on the map

    def __init__(
        self,
        ref_map: ReferenceMap,
        reference_ids: np.ndarray | None = None,
        config: SurfMatchConfig | None = None,
    ) -> None:
        self.ref_map = ref_map
        self.config = config or SurfMatchConfig()
        all_ids = np.asarray(ref_map.image_ids, dtype=np.int64)
        if reference_ids is not None and np.array_equal(np.sort(reference_ids), np.sort(all_ids)):
            reference_ids = None  # every reference: the map's own index serves
        if reference_ids is None:
            self.reference_ids = all_ids
            self._index: faiss.Index | None = None  # the map's own index
            self._local_owner: np.ndarray | None = None
            local_images = np.zeros(0, dtype=np.int64)
        else:
            wanted = np.asarray(reference_ids, dtype=np.int64)
            rows = np.sort(ref_map.row_of(wanted))  # raises NotFound for unknown ids
            self.reference_ids = all_ids[rows]
            keep = np.flatnonzero(np.isin(ref_map.desc_image, self.reference_ids))
            desc = np.ascontiguousarray(ref_map.descriptors[keep], dtype=np.float32)
            self._index = _subset_index(desc) if desc.shape[0] else None
            local_images = np.asarray(ref_map.desc_image, dtype=np.int64)[keep]
        # Lookup from image id to reference index (-1 = not a reference).
        owners = getattr(ref_map, "descriptor_owners", None)  # cheaper than every descriptor's
        owners = np.asarray(ref_map.desc_image if owners is None else owners)
        top = int(max(all_ids.max(initial=0), owners.max(initial=0)))
        self._ref_index = np.full(top + 2, -1, dtype=np.int64)
        self._ref_index[self.reference_ids] = np.arange(self.reference_ids.size)
        if reference_ids is not None:
            self._local_owner = self._ref_index[local_images]

    def _search(self, desc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(dist (Q, k) squared L2, owner (Q, k) reference index or -1)."""
        k = self.config.knn
        if self._local_owner is None:
            dist, ids = self.ref_map.search(desc, k)
            img = np.where(ids >= 0, self.ref_map.image_of(np.maximum(ids, 0)), -1)
            owner = np.where(img >= 0, self._ref_index[np.maximum(img, 0)], -1)
            return dist, owner
        if self._index is None:
            empty = np.full((desc.shape[0], k), -1, dtype=np.int64)
            return np.full(empty.shape, np.inf, dtype=np.float32), empty
        dist, ids = self._index.search(desc, k)
        owner = np.where(ids >= 0, self._local_owner[np.maximum(ids, 0)], -1)
        return dist, owner

    def score_features(self, features: Features) -> np.ndarray:
        """(R,) float64 votes of a query's SURF features (aligned with ``reference_ids``).

        Only the first ``max_query_descriptors`` rows are searched: features are strongest
        first (``app.features.detect_and_describe``, stored map features alike).
        """
        n_refs = self.reference_ids.size
        desc = np.ascontiguousarray(
            features.descriptors[: self.config.max_query_descriptors], dtype=np.float32
        )
        if desc.shape[0] == 0 or n_refs == 0:
            return np.zeros(n_refs, dtype=np.float64)
        dist, owner = self._search(desc)
        return ratio_votes(dist, owner, n_refs, self.config.ratio).astype(np.float64)

    def query_surf_config(self) -> SurfConfig:
        """The map's SURF settings, keeping only as many keypoints as the search will use.

        Detection keeps the strongest keypoints first, so describing only the first
        ``max_query_descriptors`` gives exactly the rows ``score_features`` would search,
        without computing descriptors that would be thrown away.
        """
        config = self.ref_map.config
        cap = self.config.max_query_descriptors
        if cap is None or (config.max_keypoints is not None and config.max_keypoints <= cap):
            return config
        return replace(config, max_keypoints=cap)

    def _upload_features(self, gray: np.ndarray) -> Features:
        """An uploaded photo prepared and extracted as the map's photos were
        (``app.describe.extract.describe_upload``), as many keypoints as the search uses."""
        cap = self.query_surf_config().max_keypoints
        return describe_upload(self.ref_map, to_gray(gray), cap).keypoints()

    def score_image(self, gray: np.ndarray) -> np.ndarray:
        """(R,) float64 votes of an uploaded photo."""
        return self.score_features(self._upload_features(gray))

    def score_map_image(self, image_id: int) -> np.ndarray:
        """(R,) float64 votes of a photo of the map, from its stored features."""
        return self.score_features(self.ref_map.features(int(image_id)))

    def judge_features(self, features: Features, exclude: int | None = None) -> Judged:
        """The votes of a query's features and the verdict of the fixed bounds on them: too
        few features, or too few votes for the best reference. The reference ``exclude``
        (leave-one-out) scores -inf and is left out of the evidence (``{"best": votes}``)."""
        scores = self.score_features(features)
        if exclude is not None:
            scores[self.reference_ids == int(exclude)] = -np.inf
        n_features = len(features.descriptors)
        best = float(np.max(scores)) if scores.size else 0.0
        evidence = {"best": best}
        cfg = self.config
        if n_features < cfg.min_features:
            reason: str | None = f"too few features ({n_features} < {cfg.min_features})"
        elif best < cfg.min_matches:
            reason = f"best has {best:.0f} < {cfg.min_matches} matches"
        else:
            reason = None
        return Judged(scores, Verdict(reason is None, reason, evidence), n_features=n_features)

    def judge_image(self, gray: np.ndarray) -> Judged:
        """Votes and verdict of an uploaded photo."""
        return self.judge_features(self._upload_features(gray))

    def judge_map_image(self, image_id: int, exclude: int | None = None) -> Judged:
        """Votes and verdict of a photo of the map, from its stored features."""
        return self.judge_features(self.ref_map.features(int(image_id)), exclude)


class SurfBackend:
    """The SURF/FAISS voting backend (registered as ``surf``)."""

    name = "surf"
    higher_is_better = True
    fixed_rule: str | None = "min_features / min_matches (service settings)"

    def __init__(self, config: SurfMatchConfig | None = None) -> None:
        self.config = config or SurfMatchConfig()

    def prepare(self, ref_map: ReferenceMap, reference_ids: np.ndarray | None = None) -> SurfScorer:
        """A scorer over all references (the map's index) or a subset (an in-memory index)."""
        return SurfScorer(ref_map, reference_ids, self.config)
