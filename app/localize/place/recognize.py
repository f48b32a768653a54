"""Place recognition of one query photo: which reference shows the same place, verified.

The pipeline (measured on the GardensPoint dev half by day and by night, docs/place-recognition.md):

1. The query is prepared and described as the map's photos were (``app.describe.extract``); its
   strongest ``query_descriptors`` are searched once over all reference descriptors (k-NN,
   ``knn`` neighbours each, the map's FAISS index).
2. Appearance (``app.localize.place.fusion``): ratio-test votes per reference from that search, the
   cosine of VLAD and of HOG with each reference (when the map stores them), z-scored and
   summed.
3. Verification (``app.localize.verify``): the ``shortlist`` best references of each condition
   (``round``) are checked by fundamental-matrix RANSAC on the matches the k-NN search already
   found (XFeat maps: on mutual nearest neighbours of the pair, ``pair_ratio``), in the map's
   working pixels; the reference with most inliers wins, appearance breaking ties.
4. Zoom (``app.localize.place.zoom``): of the winner's place, the reference taken where the query
   was, from the trend of the inliers' keypoint sizes, or their spread for features without
   a scale (when the trend is significant).
5. Decision (``app.localize.place.decision``): localized when the winner's inliers are well above
   what chance gives and no far-away reference verifies nearly as well; a confidence 0..1.

Everything the decision saw is kept in ``app.localize.evidence.Evidence``, over all
references: a caller that follows a robot over many frames can weigh it itself.

With a ``Prior`` (``app.localize.place.prior``) only the references within its radius are
candidates, and of those, when they are many, the best by whole-image likeness
(``app.localize.place.candidates.prior_best``): the k-NN search runs over their descriptors
alone (exactly, or over the whole index with the others' matches dropped when they are too
many), the cues are z-scored among them, and the answer never names another reference; in
the evidence the others carry no votes and the candidates' lowest appearance. A prior that
does not ``compare`` (a robot session's own) leaves the search and the cues as without it
and narrows the verified shortlist, and the answer, to its references.

On a two-stage map (``app.localize.place.shortlist``) the first stage's references are the
candidates (the pool; with a comparing prior, the prior's best as above): the k-NN search
runs over their local descriptors alone, read from storage, the cues are z-scored among them, and
the answer names one of them; in the evidence the others carry no votes and the candidates'
lowest appearance.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import overload

import numpy as np

from app.describe.extract import ImageFeatures
from app.describe.global_desc import vlad
from app.describe.photo_prep import to_working_pixels
from app.localize.evidence import Evidence
from app.localize.place.candidates import (
    answerable_rows,
    compared_rows,
    pool_search,
    prior_best,
    within_prior,
)
from app.localize.place.confidence import ConfidenceTable
from app.localize.place.decision import (
    Decision,
    confidence_of,
    decide,
    place_radius,
)
from app.localize.place.fusion import fuse, shortlist
from app.localize.place.prior import Prior
from app.localize.place.references import References, references
from app.localize.place.settings import RecognitionConfig, recognition_config
from app.localize.place.shortlist import candidate_rows, pool_knn
from app.localize.place.zoom import along_route, log_spread_zoom, log_zoom
from app.localize.verify import (
    MIN_MATCHES,
    fundamental_mask,
    knn_putatives,
    mutual_matches,
    one_to_one,
)
from app.maps.calibration_meta import MapCalibration
from app.maps.exact_knn import spread
from app.maps.model import ReferenceMap

# Inliers nearer their centre than this share of the working width are left out of the
# spread zoom (2 % of 640: 13 px, where 1 px of noise is under 8 % of the ratio).
SPREAD_MIN_RADIUS = 0.02


@dataclass(frozen=True)
class Recognition:
    """The evidence, the decision (its ``winner`` indexes the shortlist), the references in
    answer order (R,) int64 indices (the winner, the other verified ones by inliers, then
    the rest by appearance; with a prior, its candidates alone), a confidence per reference
    (R,) float64 (NaN: not verified) and the milliseconds of the search (with the fusion), of
    the verification and, of the search, of the k-NN search alone."""

    evidence: Evidence
    decision: Decision
    order: np.ndarray
    confidences: np.ndarray
    search_ms: float
    verify_ms: float
    knn_ms: float = 0.0


def recognize(
    ref_map: ReferenceMap,
    query: ImageFeatures,
    config: RecognitionConfig | None = None,
    prior: Prior | None = None,
) -> Recognition:
    """Recognise the place of a query's features (``app.describe.extract.describe_upload``,
    strongest first, pixels of the photo) among the map's references (those ``prior`` allows;
    at least one must be)."""
    cfg = config or recognition_config(ref_map)
    refs = references(ref_map)
    radius = place_radius(ref_map.meta, refs.spacing, cfg.decision.radius_spacings)
    n = len(refs.image_ids)
    answerable = None if prior is None else np.flatnonzero(prior.contains(refs.positions))
    if answerable is not None and not len(answerable):
        raise ValueError(f"no reference of the map lies {prior.describe() if prior else ''}")
    t0 = time.perf_counter()
    desc = np.ascontiguousarray(query.descriptors[: cfg.query_descriptors], np.float32)
    two_stage = getattr(ref_map, "first_stage", None) is not None
    wants = cfg.use_vlad or two_stage
    qv = vlad(desc, refs.words) if wants and refs.words is not None and len(refs.words) else None
    if prior is not None and prior.compare and answerable is not None:
        answerable = prior_best(ref_map, refs, answerable, desc, query.hog, qv, cfg)
        first = None  # the prior's own best by whole-image likeness stand for the first stage
    else:
        first = candidate_rows(ref_map, query, desc, cfg, qv)  # None: every reference
    pool = compared_rows(first, answerable, prior, cfg)
    rows, cand_of, dids, d1, votes, knn_ms = _search(
        ref_map, refs, desc, cfg, pool, two_stage=two_stage
    )  # fmt: skip
    sub = slice(None) if pool is None else pool
    vlad_sim = hog_sim = None
    if cfg.use_vlad and refs.vlad is not None and qv is not None and len(desc):
        vlad_sim = refs.vlad[sub] @ qv.astype(np.float64)
    if cfg.use_hog and refs.hog is not None and query.hog is not None:
        hog_sim = refs.hog[sub] @ np.asarray(query.hog, np.float64)
    fused = fuse([votes[sub], vlad_sim, hog_sim])
    cand = shortlist(fused, refs.conditions[sub], cfg.shortlist)
    if pool is not None:  # back to all references: the others carry the lowest appearance
        cand = pool[cand]
        fused = _spread(fused, pool, n)
        vlad_sim, hog_sim = _spread(vlad_sim, pool, n), _spread(hog_sim, pool, n)
    if prior is not None and answerable is not None and not prior.compare:
        # the prior's best places verified beside the map's
        seen = answerable_rows(pool, answerable)
        assert seen is not None
        near = seen[shortlist(fused[seen], refs.conditions[seen], cfg.shortlist)]
        cand = np.concatenate([near, cand[~np.isin(cand, near)]])
    t1 = time.perf_counter()
    inliers, zoom, zoom_se = _verify(
        ref_map, refs, query, desc, cand, rows, cand_of, dids, d1, cfg
    )  # fmt: skip
    t2 = time.perf_counter()
    cand_pos = refs.positions[cand]
    table = ConfidenceTable.from_json(MapCalibration.of(ref_map.meta).confidence_table)
    decision = decide(inliers, np.arange(len(cand)), cand_pos, radius, cfg.decision, table)
    if prior is not None and answerable is not None and not prior.compare:
        decision = within_prior(decision, inliers, cand, answerable, cand_pos, radius, cfg, table)
    if cfg.use_zoom:
        there = along_route(
            decision.winner, inliers, zoom, zoom_se, cand_pos, 2.0 * radius,
            cfg.decision.null_inliers, cfg.decision.ambiguity,
            nearest_zero=cfg.zoom_cue == "spread",
        )  # fmt: skip
        decision = replace(decision, winner=there)
    winner = int(cand[decision.winner]) if decision.winner >= 0 else -1
    rule = cfg.decision
    evidence = Evidence(
        refs.image_ids, refs.positions, refs.conditions, fused, 0.0, cand, inliers,
        float(rule.null_inliers), float(rule.trusted_inliers or rule.min_inliers), winner,
        decision.second, radius, votes, vlad_sim, hog_sim, zoom, zoom_se,
    )  # fmt: skip
    order, conf = _answer_order(
        fused, cand, inliers, decision, refs.positions, radius, cfg, n,
        answerable_rows(pool, answerable), table,
    )  # fmt: skip
    return Recognition(
        evidence, decision, order, conf, (t1 - t0) * 1e3, (t2 - t1) * 1e3, knn_ms
    )  # fmt: skip


@overload
def _spread(cue: np.ndarray, pool: np.ndarray, n: int) -> np.ndarray: ...
@overload
def _spread(cue: None, pool: np.ndarray, n: int) -> None: ...
def _spread(cue: np.ndarray | None, pool: np.ndarray, n: int) -> np.ndarray | None:
    """(R,) a cue of the ``pool`` rows over all references, the others at its lowest."""
    if cue is None:
        return None
    out = np.full(n, float(cue.min()) if len(cue) else 0.0)
    out[pool] = cue
    return out


def _search(
    ref_map: ReferenceMap,
    refs: References,
    desc: np.ndarray,
    cfg: RecognitionConfig,
    pool: np.ndarray | None = None,
    two_stage: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """(query rows, reference indices, descriptor ids, squared distances) of the putative
    matches, sorted by reference, the votes (R,) float64, from one k-NN search (over the
    ``pool`` rows' descriptors only, when given: read from storage on a ``two_stage`` map),
    and the milliseconds of that search."""
    n = len(refs.image_ids)
    if len(desc) == 0 or n == 0:
        e = np.zeros(0, np.int64)
        return e, e, e, np.zeros(0), np.zeros(n), 0.0
    t0 = time.perf_counter()
    got = None
    if pool is not None and two_stage:
        got = pool_knn(ref_map, refs, desc, cfg, pool)
    elif pool is not None:
        got = pool_search(ref_map, refs, desc, cfg, pool)
    dist, ids = got if got is not None else ref_map.search(desc, cfg.knn, cfg.ef_search)
    knn_ms = (time.perf_counter() - t0) * 1e3
    image = np.where(ids >= 0, ref_map.image_of(np.maximum(ids, 0)), -1)
    owner = np.where(image >= 0, refs.row_of_image[np.maximum(image, 0)], -1)
    if pool is not None and got is None:  # the whole index was searched: keep the pool's
        inside = np.zeros(n + 1, bool)
        inside[pool] = True
        owner = np.where(inside[owner], owner, -1)
    rows, cand_of, dids, d1 = knn_putatives(dist, ids, owner, cfg.match_ratio)
    voted = cand_of if cfg.vote_ratio == cfg.match_ratio else None
    if voted is None:
        voted = knn_putatives(dist, ids, owner, cfg.vote_ratio)[1]
    votes = np.bincount(voted, minlength=n).astype(np.float64)
    return rows, cand_of, dids, d1, votes, knn_ms


def _verify(
    ref_map: ReferenceMap,
    refs: References,
    query: ImageFeatures,
    desc: np.ndarray,
    cand: np.ndarray,
    rows: np.ndarray,
    cand_of: np.ndarray,
    dids: np.ndarray,
    d1: np.ndarray,
    cfg: RecognitionConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(S,) int64 fundamental-matrix inliers of each candidate, from its putative matches (or,
    with ``pair_ratio``, from matching the query's searched descriptors ``desc`` with it
    exhaustively), and (S,) float64 the zoom of those inliers and its standard error."""
    width = refs.working_width or int(query.width)
    px = cfg.ransac_threshold * width
    lo = np.searchsorted(cand_of, cand, side="left")
    hi = np.searchsorted(cand_of, cand, side="right")
    out = np.zeros(len(cand), np.int64)
    zoom = np.full(len(cand), np.nan)
    zoom_se = np.full(len(cand), np.nan)

    def one(j: int) -> None:
        c = cand[j]
        if cfg.pair_ratio is None and hi[j] - lo[j] < MIN_MATCHES:
            return
        ref = ref_map.features(int(refs.image_ids[c]))
        if cfg.pair_ratio is not None:
            qi, ri = mutual_matches(desc, ref.descriptors, cfg.pair_ratio)
        else:
            sl = slice(lo[j], hi[j])
            keep = one_to_one(rows[sl], dids[sl], d1[sl])
            qi, ri = rows[sl][keep], ref_map.keypoint_of(dids[sl][keep])
        xa = to_working_pixels(np.asarray(query.xy)[qi], int(query.width), width)
        xb = to_working_pixels(np.asarray(ref.xy)[ri], int(refs.widths[c]), width)
        mask = fundamental_mask(xa, xb, px)
        out[j] = int(mask.sum())
        if not out[j]:
            return
        if cfg.zoom_cue == "spread":
            zoom[j], zoom_se[j] = log_spread_zoom(xa[mask], xb[mask], SPREAD_MIN_RADIUS * width)
        else:
            zoom[j], zoom_se[j] = log_zoom(
                np.asarray(query.size)[qi[mask]] / float(query.width),
                np.asarray(ref.size)[ri[mask]] / float(refs.widths[c]),
            )

    # side by side on the request's threads, most putative matches first: OpenCV's RANSAC
    # releases the GIL and seeds itself per candidate, so the inliers are those of one thread
    spread(one, len(cand), np.argsort(lo - hi, kind="stable").tolist())
    return out, zoom, zoom_se


def _answer_order(
    fused: np.ndarray,
    cand: np.ndarray,
    inliers: np.ndarray,
    decision: Decision,
    positions: np.ndarray,
    radius: float,
    cfg: RecognitionConfig,
    n: int,
    pool: np.ndarray | None = None,
    table: ConfidenceTable | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(order, confidences (R,)): see ``Recognition``; with a ``pool``, the order holds its
    rows alone."""
    conf = np.full(n, np.nan)
    pos = positions[cand]
    for j, c in enumerate(cand):
        far = np.linalg.norm(pos - pos[j], axis=1) > radius
        second = int(inliers[far].max()) if far.any() else 0
        raw = confidence_of(int(inliers[j]), second, cfg.decision)
        conf[c] = raw if table is None else table(raw)
    if decision.winner >= 0:
        conf[cand[decision.winner]] = decision.confidence
    verified = [int(cand[j]) for j in np.lexsort((np.arange(len(cand)), -inliers))]
    if decision.winner >= 0:
        first = int(cand[decision.winner])
        verified = [first] + [c for c in verified if c != first]
    if pool is not None:  # a prior's answer names its references alone
        allowed = set(pool.tolist())
        verified = [c for c in verified if c in allowed]
    rest = np.argsort(-fused, kind="stable")
    rest = rest[~np.isin(rest, cand)]
    if pool is not None:
        rest = rest[np.isin(rest, pool)]
    return np.concatenate([np.array(verified, np.int64), rest]).astype(np.int64), conf
