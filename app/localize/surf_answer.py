"""``localize`` with backend ``surf``: place recognition, then the 6-DoF pose where possible.

The query is prepared and described as the map's photos were (``app.describe.extract``), its
place recognised and verified (``app.localize.place.recognize``); the answer's matches are the
references in recognition's order (the verified winner first), each with its raw ``score``
(ratio-test votes), its geometric ``inliers`` and a ``confidence``. ``localized`` follows the
decision rule of ``app.localize.place.decision`` (and the service's min-features / min-matches
settings), unless the metric pose decides: where the map has 3D points and the photo a
camera, a photo that recognition refuses (too few two-view inliers, or a far reference that
verifies nearly as well: two photos of one facade taken metres apart) still gets its pose
sought on recognition's ranked shortlist, and a pose that passes its own checks
(``app.localize.pose.estimate``: inliers above what photos of other places reach, spread in
the photo and in space, near the map) makes the answer localized. Its matches and estimate
are then those of any localized answer: recognition's order, the selected average of their
positions (the place answer keeps one meaning whatever decided; the metric answer is the
``pose`` beside it, with its covariance). A refusal keeps the matches and the evidence, so a
caller sees what was close, and ``pose_reason`` says why there is no pose either.
The pose step reuses recognition's two-view inliers instead of verifying references again.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from app.describe.extract import describe_upload
from app.localize.options import LocalizeOptions
from app.localize.place.recognize import Recognition, recognize
from app.localize.place.settings import recognition_config
from app.localize.pose.estimate import PoseOutcome
from app.localize.pose.step import no_pose_reason, pose_possible, pose_step, with_inliers
from app.localize.result import (
    LocalizeResult,
    Match,
    Timings,
    averages_and_estimate,
    refused_result,
)
from app.maps.model import ReferenceMap


def _matches(ref_map: ReferenceMap, rec: Recognition, k: int) -> tuple[Match, ...]:
    ev = rec.evidence
    votes = ev.votes if ev.votes is not None else ev.scores
    inliers = dict(zip(ev.shortlist.tolist(), ev.inliers.tolist(), strict=True))
    out = []
    for r, i in enumerate(rec.order[:k]):
        image_id = int(ev.reference_ids[i])
        m = ref_map.image(image_id)
        c = float(rec.confidences[i])
        out.append(
            Match(
                r + 1, image_id, m.name, m.label, float(votes[i]),
                np.asarray(m.position, np.float64), m.orientation, inliers.get(int(i)),
                None if np.isnan(c) else c,
            )
        )  # fmt: skip
    return tuple(out)


def localize_place(
    ref_map: ReferenceMap, gray: np.ndarray, backend: str, options: LocalizeOptions
) -> LocalizeResult:
    """The SURF place-recognition answer for a (H, W) uint8 photo (``app.localize.localize``),
    among the references ``options.prior`` allows."""
    k, min_matches, min_features = options.k, options.min_matches, options.min_features
    prior = options.prior
    intrinsics, pose, with_pose = options.intrinsics, options.pose, options.with_pose
    cfg = options.recognition or recognition_config(ref_map)
    t0 = time.perf_counter()
    seek_pose = with_pose and pose_possible(ref_map, intrinsics)
    keypoints = max(cfg.query_descriptors, pose.query_keypoints if seek_pose else 0)
    query = describe_upload(ref_map, gray, keypoints)
    n_features = len(query.xy)
    t1 = time.perf_counter()
    if n_features < min_features:
        few = (
            f"too few features ({n_features} < {min_features}); try a sharper photo with "
            "more texture"
        )
        return refused_result(few, Timings((t1 - t0) * 1e3, 0.0), n_features, backend)
    if len(ref_map.image_ids) == 0:
        return refused_result(
            "the map has no reference photos", Timings((t1 - t0) * 1e3, 0.0), n_features, backend
        )
    if prior is not None and not prior.contains(ref_map.positions).any():
        return refused_result(
            f"no reference of the map lies {prior.describe()}", Timings((t1 - t0) * 1e3, 0.0),
            n_features, backend,
        )  # fmt: skip
    rec = recognize(ref_map, query, cfg, prior)
    timings = Timings((t1 - t0) * 1e3, rec.search_ms, 0.0, rec.verify_ms, rec.knn_ms)
    matches = _matches(ref_map, rec, k)
    decision, ev = rec.decision, rec.evidence
    votes = ev.votes if ev.votes is not None else ev.scores
    reason: str | None = decision.reason
    # Votes count the k-NN search's matches; a pair-matched detector's inliers are its own.
    if reason is None and cfg.pair_ratio is None and votes[ev.winner] < min_matches:
        reason = (
            f"no reference with enough matches (the answer has {int(votes[ev.winner])} < "
            f"{min_matches}); the photo may show a place the map does not cover"
        )
    verified = {
        int(ev.reference_ids[i]): int(n) for i, n in zip(ev.shortlist, ev.inliers, strict=True)
    }
    ranked = ev.reference_ids[rec.order]
    features = query if with_pose else None
    if reason is not None and not seek_pose:
        why = f"not localized: {reason}"
        if with_pose:
            why += f"; no pose sought: {no_pose_reason(ref_map, intrinsics)}"
        return refused_result(reason, timings, n_features, backend, matches, ev, why)
    geo = pose_step(
        ref_map, ranked, features, gray.shape, len(matches), intrinsics, pose, verified
    )  # fmt: skip
    timings = replace(timings, pose_ms=geo.ms)
    if prior is not None and geo.pose is not None and not prior.contains(geo.pose.position)[0]:
        # the photo's metric pose and the prior disagree: neither answer can be trusted
        off = (
            f"the pose lies outside the prior ({prior.describe()}): the photo is not where "
            "the prior says"
        )
        return refused_result(off, timings, n_features, backend, matches, ev)
    if reason is not None and geo.pose is None:
        why = f"not localized: {reason}; no pose either: {geo.reason}"
        return refused_result(reason, timings, n_features, backend, matches, ev, why)
    if with_pose:
        matches = with_inliers(matches, geo, options.rerank)
    elif options.rerank:
        matches = with_inliers(matches, _kept(matches), True)
    averages, estimate = averages_and_estimate(ref_map, backend, matches)
    return LocalizeResult(
        True, None, matches, averages, estimate, timings, n_features, backend, geo.pose,
        geo.reason, ev,
    )  # fmt: skip


def _kept(matches: tuple[Match, ...]) -> PoseOutcome:
    """A pose outcome carrying the matches' own inliers (to re-rank without a pose)."""
    return PoseOutcome(None, None, tuple(m.inliers for m in matches), 0, 0.0)
