"""ICP-BP on uploaded photos: lift the photo to the map's 3D points, and judge the answer.

An uploaded photo has no observed points, so it is lifted: its SURF descriptors are matched
(nearest neighbour + Lowe's ratio test) to the map points' mean descriptors, and the matched
points stand for its observed set. The mean descriptors are those of the scorer's own
references (the map's rule, ``app.maps.generation_write.point_descriptors``, over them only):
for the whole map they are the map's stored ones, and a calibration that scores the map's
odd photos against its even ones never matches a photo against its own descriptors. It is
compared with the references' keypoint-detected points (observations with one of the
reference's keypoints within ``lift_radius_px``), the same kind of set, built on the first
upload: a lifted photo holds only points matched by its keypoints, a small part of what it
observes, and comparing it with the references' full observed sets would compare a sample
with a whole.

Refusal (``rules``; bounds calibrated on the map, ``app.backends.refusal``):

- too few distinctive lifted points (``distinctive``: map points matched at Lowe's stricter
  ``distinct_ratio``, 0.7 as SURF's voting uses; never fewer than the ``min_points`` an
  alignment needs). The lax 0.9 ratio that builds the query's set lets a photo of anything
  match ~100 points of a 4,000-point map; at 0.7, photos of other places match 0-4 and the
  map's own photos 28-60 (measured on the 478-photo paper map). The bound is half the
  weakest genuine count (slack 0.5): a photo taken between two references matches fewer of
  their points, and chance matches stay an order of magnitude below;
- a mean edit cost per point of the best pair above the map's own photos' (``residual`` =
  best distance / (tau * (n + m)), 0 = the aligned sets coincide, 1 = nothing pairs up);
- a best distance not clearly below the others (``contrast`` = best / median distance).
  Both overlap between photos of the map and of other places (on the paper map, 0.34-0.67
  against 0.52-0.65 for the residual), so their bounds only catch what is far outside the
  map's own photos (slack 1.1).
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from app.backends.refusal import Judged, Rule, Verdict, contrast, judge
from app.errors import BackendUnavailable, NotFound


def rules(min_points: int) -> tuple[Rule, ...]:
    """ICP-BP's refusal rules (module docstring); ``lifted`` never below ``min_points``."""
    return (
        Rule(
            "distinctive",
            upper=False,
            floor=float(min_points),
            slack=0.5,
            message="only {value:.0f} of the photo's SURF features matched the map's 3D points "
            "distinctively (need {limit:.0f}); the photo may show a place the map does not "
            "cover",
        ),
        Rule(
            "residual",
            upper=True,
            slack=1.1,
            message="the best reference's points do not line up with the photo's (mean edit "
            "cost {value:.3f} of tau per point > {limit:.3f}); ICP-BP cannot tell where this "
            "photo was taken",
        ),
        Rule(
            "contrast",
            upper=True,
            slack=1.1,
            message="the best ICP-BP distance is not clearly below the others (best / median "
            "= {value:.3f} > {limit:.3f}); ICP-BP cannot tell where this photo was taken",
        ),
    )


class Uploads:
    """The upload side of one prepared ICP-BP scorer (``app.backends.icp_bp.IcpBpScorer``)."""

    def __init__(self, scorer: Any) -> None:
        self.scorer = scorer
        self.rules = rules(scorer.config.min_points)
        self._lock = threading.Lock()
        # (FAISS index over the usable point descriptors, their point indices), on first use
        self._point_index: tuple[Any, np.ndarray] | None = None
        self._sets: Any = None

    def _reference_descriptors(self) -> np.ndarray | None:
        """(P, D) mean descriptors of the points from the references' keypoints (NaN rows for
        points no reference keypoint saw); None when the map has no observation pixels."""
        from app.maps.generation_write import point_descriptors

        ref_map = self.scorer.ref_map
        if getattr(ref_map, "observations", None) is None:
            return None
        stored = ref_map.point_descriptors
        if stored is not None and np.array_equal(self.scorer.reference_ids, ref_map.image_ids):
            return np.asarray(stored)  # every photo is a reference: the map's own means
        ids = [int(i) for i in self.scorer.reference_ids]
        feats = {i: ref_map.features(i) for i in ids}
        seen = [ref_map.observations(i) for i in ids]
        obs_point = np.concatenate([p for p, _ in seen]) if seen else np.zeros(0, np.int64)
        owners = [np.full(len(p), i, np.int64) for i, (p, _) in zip(ids, seen, strict=True)]
        obs_image = np.concatenate(owners) if owners else np.zeros(0, np.int64)
        obs_xy = np.concatenate([xy for _, xy in seen]) if seen else np.zeros((0, 2))
        dim = int(next((f.descriptors.shape[1] for f in feats.values()), 64))
        return point_descriptors(len(self.scorer.points), dim, feats, obs_point, obs_image, obs_xy)

    def _index(self) -> tuple[Any, np.ndarray]:
        import faiss

        scorer = self.scorer
        with self._lock:
            if self._point_index is None:
                point_desc = self._reference_descriptors()
                if point_desc is None:
                    point_desc = scorer.ref_map.point_descriptors
                if point_desc is None or len(point_desc) != len(scorer.points):
                    raise BackendUnavailable(
                        f"map {scorer.ref_map.name!r} has no descriptors for its 3D points, so "
                        "an uploaded photo cannot be lifted to them; rebuild the map "
                        "(`python -m app map rebuild`)"
                    )
                desc = np.asarray(point_desc, dtype=np.float32)
                usable = np.flatnonzero(np.isfinite(desc).all(axis=1))  # NaN: seen by none
                index = faiss.IndexFlatL2(desc.shape[1])
                index.add(np.ascontiguousarray(desc[usable]))
                self._point_index = (index, usable)
            return self._point_index

    def lift_descriptors(self, descriptors: np.ndarray) -> tuple[np.ndarray, int]:
        """((k,) int64 map points matched by (n, D) SURF descriptors at ``lift_ratio``, the
        number of distinct points matched at the stricter ``distinct_ratio``)."""
        index, usable = self._index()
        desc = np.ascontiguousarray(descriptors, dtype=np.float32)
        if len(desc) == 0 or index.ntotal < 2:
            return np.zeros(0, dtype=np.int64), 0
        dist, ids = index.search(desc, 2)
        cfg = self.scorer.config
        found = ids[:, 0] >= 0

        def passing(ratio: float) -> np.ndarray:  # squared distances
            return found & ((ids[:, 1] < 0) | (dist[:, 0] < ratio**2 * dist[:, 1]))

        lifted = np.unique(usable[ids[passing(cfg.lift_ratio), 0]]).astype(np.int64)
        distinctive = len(np.unique(ids[passing(cfg.distinct_ratio), 0]))
        return lifted, distinctive

    def lift(self, gray: np.ndarray) -> tuple[np.ndarray, int, int]:
        """(map points matched by an uploaded (H, W) uint8 photo, distinctive matches, its
        SURF feature count)."""
        # Imported here: the SURF extractor is only needed for uploaded photos.
        from app.describe.extract import describe_upload
        from app.features import to_gray

        features = describe_upload(self.scorer.ref_map, to_gray(gray)).keypoints()
        lifted, distinctive = self.lift_descriptors(features.descriptors)
        return lifted, distinctive, int(len(features.descriptors))

    def _detected(self, image_id: int) -> np.ndarray:
        """(k,) int64 points a map photo observes at one of its own keypoints (what a lifted
        photo can match); the observed points when the map has no per-observation pixels."""
        scorer = self.scorer
        observations = getattr(scorer.ref_map, "observations", None)
        if observations is None:
            return np.asarray(scorer.ref_map.observed_points(int(image_id)), np.int64)
        point_idx, xy = observations(int(image_id))
        kp_xy = np.asarray(scorer.ref_map.features(int(image_id)).xy, dtype=np.float64)
        if len(point_idx) == 0 or len(kp_xy) == 0:
            return np.zeros(0, dtype=np.int64)
        radius = scorer.config.lift_radius_px
        dist, _ = cKDTree(kp_xy).query(xy, k=1, distance_upper_bound=radius)
        return np.asarray(point_idx, np.int64)[np.isfinite(dist)]

    def reference_sets(self) -> Any:
        """The references' detected-point sets (``PointSets``), built once."""
        with self._lock:
            if self._sets is None:
                ids = self.scorer.reference_ids
                self._sets = self.scorer.point_sets([self._detected(int(i)) for i in ids])
            return self._sets

    def judge_lifted(
        self, matched: np.ndarray, distinctive: int, n_features: int, exclude: int | None = None
    ) -> Judged:
        """Scores and verdict of a query lifted to the map points ``matched`` (k,) int64 with
        ``distinctive`` strict matches; the reference ``exclude`` (leave-one-out) scores +inf
        and is left out of the evidence."""
        scorer = self.scorer
        sets = self.reference_sets()
        cfg = scorer.config
        if len(matched) < cfg.min_points:
            scores = scorer.score_points(np.zeros((0, 3)), np.zeros(0, np.int64), sets)
            evidence = {"lifted": float(len(matched)), "distinctive": float(distinctive)}
            verdict = judge(evidence, self.rules, scorer.limits)
            if verdict.ok:
                verdict = Verdict(
                    False,
                    f"only {len(matched)} of the photo's {n_features} SURF features matched the "
                    f"map's 3D points, too few to align (need {cfg.min_points})",
                    evidence,
                )
            return Judged(scores, verdict, scored=False, n_features=n_features)
        points, full = scorer.query_set(matched)
        if len(points) < cfg.min_points:  # too few salient among the matches: use them all
            full = np.unique(matched)
            points = scorer.points[scorer.cap(full)]
        scores = scorer.score_points(points, full, sets)
        if exclude is not None:
            scores = np.where(scorer.reference_ids == int(exclude), np.inf, scores)
        best = int(np.argmin(scores))
        denominator = cfg.deletion_cost * (len(points) + len(sets.points[best]))
        evidence = {
            "lifted": float(len(matched)),
            "distinctive": float(distinctive),
            "points": float(len(points)),
            "residual": float(scores[best] / denominator) if denominator > 0 else 1.0,
            "contrast": contrast(scores[np.isfinite(scores)]),
        }
        comparable = sets.trees[best] is not None
        verdict = judge(evidence, self.rules, scorer.limits)
        if not comparable:
            verdict = Verdict(
                False,
                "no reference has enough salient points to be aligned with the photo's",
                evidence,
            )
        return Judged(scores, verdict, scored=comparable, n_features=n_features)

    def judge_image(self, gray: np.ndarray) -> Judged:
        matched, distinctive, n_features = self.lift(gray)
        return self.judge_lifted(matched, distinctive, n_features)

    def judge_map_image(self, image_id: int, exclude: int | None = None) -> Judged:
        """As an upload of a map photo would be judged, from its stored descriptors."""
        ref_map = self.scorer.ref_map
        if int(image_id) not in set(np.asarray(ref_map.image_ids).tolist()):
            raise NotFound(f"image {image_id} is not in map {ref_map.name!r}")
        descriptors = ref_map.features(int(image_id)).descriptors
        lifted, distinctive = self.lift_descriptors(descriptors)
        return self.judge_lifted(lifted, distinctive, int(len(descriptors)), exclude)
