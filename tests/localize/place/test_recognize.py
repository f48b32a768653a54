"""Place recognition's parts: putatives from one k-NN search, fusion, the decision, rounds."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.localize import localize
from app.localize.place.decision import DecisionConfig, confidence_of, decide, place_radius
from app.localize.place.fusion import fuse, shortlist, zscore
from app.localize.place.references import reference_spacing
from app.localize.verify import knn_putatives, one_to_one
from app.maps.writer import MapWriter


def test_knn_putatives_match_a_per_reference_ratio_test() -> None:
    """Each (query row, reference) pair keeps its nearest hit when it passes the ratio test
    against that reference's second hit (or the row's k-th distance): checked by brute force."""
    rng = np.random.default_rng(0)
    q, k, refs = 40, 6, 5
    dist = np.sort(rng.uniform(0.1, 1.0, (q, k)), axis=1)
    owner = rng.integers(-1, refs, (q, k))
    ids = np.arange(q * k).reshape(q, k)
    rows, ref, did, d1 = knn_putatives(dist, ids, owner, 0.8)
    want = set()
    for i in range(q):
        for r in range(refs):
            hits = np.flatnonzero(owner[i] == r)
            if hits.size == 0:
                continue
            d2 = dist[i, hits[1]] if hits.size > 1 else dist[i, -1]
            if dist[i, hits[0]] < 0.64 * d2:
                want.add((i, r, int(ids[i, hits[0]])))
    assert set(zip(rows.tolist(), ref.tolist(), did.tolist(), strict=True)) == want
    assert np.all(np.diff(ref) >= 0)  # sorted by reference
    keep = one_to_one(rows, did % 7, d1)  # 7 reference keypoints: each kept once, closest
    assert len(np.unique(did[keep] % 7)) == len(keep)


def test_fusion_standardises_each_cue_and_shortlists_each_round() -> None:
    votes = np.array([0.0, 10, 20, 30, 0, 0])
    cos = np.array([0.1, 0.1, 0.1, 0.1, 0.2, 0.9])
    fused = fuse([votes, None, cos])
    np.testing.assert_allclose(fused, zscore(votes) + zscore(cos))
    assert zscore(np.ones(4)).tolist() == [0, 0, 0, 0]
    rounds = np.array([0, 0, 0, 0, 1, 1])
    cand = shortlist(fused, rounds, 2)
    assert sorted(cand.tolist()) == [2, 3, 4, 5]  # the best two of each round
    assert fused[cand].tolist() == sorted(fused[cand].tolist(), reverse=True)
    with pytest.raises(ValueError):
        fuse([None])


def test_decision_needs_inliers_above_chance_and_one_place() -> None:
    cfg = DecisionConfig()
    pos = np.array([[0.0, 0, 0], [1, 0, 0], [10, 0, 0]])
    order = np.arange(3)
    ok = decide(np.array([40, 30, 5]), order, pos, 2.5, cfg)
    assert ok.localized and ok.winner == 0 and ok.second == 5 and ok.reason is None
    weak = decide(np.array([14, 3, 2]), order, pos, 2.5, cfg)
    assert not weak.localized and "place the map does not cover" in str(weak.reason)
    far = decide(np.array([40, 30, 21]), order, pos, 2.5, cfg)
    assert not far.localized and str(far.reason).startswith("ambiguous: a reference 10")
    assert far.confidence < 0.5 <= ok.confidence
    # a tie goes to the better appearance rank
    assert decide(np.array([20, 20, 0]), np.array([1, 0, 2]), pos, 2.5, cfg).winner == 1
    assert decide(np.zeros(0, np.int64), order[:0], pos[:0], 2.5, cfg).winner == -1


def test_trusted_inliers_must_lie_above_chance() -> None:
    with pytest.raises(ValueError, match="trusted_inliers"):
        DecisionConfig(trusted_inliers=10)
    assert DecisionConfig(trusted_inliers=11).trusted_inliers == 11


def test_confidence_rises_with_inliers_and_falls_with_a_rival() -> None:
    cfg = DecisionConfig()
    c = [confidence_of(n, 0, cfg) for n in (0, 10, 15, 25, 40, 80)]
    assert c[0] == c[1] == 0.0 and all(a < b for a, b in zip(c[1:], c[2:], strict=False))
    assert 0.4 < c[2] < 0.6 and c[4] > 0.97
    assert confidence_of(40, 20, cfg) == pytest.approx(c[4] * 0.5)


def test_place_radius_is_spacings_or_the_calibrated_extent() -> None:
    pos = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [2, 0, 0], [4, 0, 0]])
    assert reference_spacing(pos) == pytest.approx(1.0)  # distinct positions: 0, 1, 2, 4
    assert reference_spacing(pos[:1]) == float("inf")
    assert place_radius(None, 1.0, 2.5) == 2.5
    meta = {"calibration": {"places": {"ridge_median": 6.0}}}
    assert place_radius(meta, 1.0, 2.5) == 6.5  # half a spacing past the farthest reference
    assert place_radius({"calibration": {"places": {"ridge_median": None}}}, 2.0, 2.5) == 5.0


def test_a_second_round_is_verified_and_can_answer(
    small_even_map_dir: Path, small_scene_dir: Path, tmp_path: Path
) -> None:
    """A darker round of a few photos added as a new round: its references are shortlisted even
    when round 0 dominates the appearance, and a dark query is answered from it."""
    shutil.copytree(small_even_map_dir, tmp_path / "map")
    writer = MapWriter(tmp_path / "map")
    m = writer.snapshot
    top = int(max(m.image(int(i)).round for i in m.image_ids))
    dark = {}
    for seq in (21, 23, 25):
        photo = cv2.imread(str(small_scene_dir / "images" / f"{seq:04d}.png"), cv2.IMREAD_GRAYSCALE)
        night = (photo.astype(np.float32) * 0.3).astype(np.uint8)
        dark[seq] = night
        rec = next(r for r in (m.image(int(i)) for i in m.image_ids) if r.sequence == seq - 1)
        writer.add(night, rec.position + np.array([0.3, 0, 0]), name=f"n{seq}.png", round=top + 1)
    m = writer.snapshot
    result = localize(m, dark[23], k=3)
    ev = result.evidence
    assert ev is not None and set(ev.conditions[ev.shortlist].tolist()) == set(
        ev.conditions.tolist()
    )
    assert top + 1 in ev.conditions.tolist()
    assert result.localized and result.matches[0].name == "n23.png"


def test_verification_on_two_threads_is_the_one_thread_answer(small_map_dir: Path) -> None:
    """A photo's candidates verify side by side on the request's threads (each RANSAC seeds
    itself): the inliers, the shortlist and the answer are those of one thread."""
    import faiss

    from app.maps.store import open_map

    ref_map = open_map(small_map_dir)
    before = faiss.omp_get_max_threads()
    try:
        for seq in (3, 11, 20):
            rec = ref_map.image(int(ref_map.image_ids[seq]))
            gray = cv2.imread(str(small_map_dir / "images" / rec.name), cv2.IMREAD_GRAYSCALE)
            got = []
            for threads in (1, 2):
                faiss.omp_set_num_threads(threads)
                res = localize(ref_map, gray, k=3, with_pose=False)
                ev = res.evidence
                assert ev is not None
                got.append((ev.inliers.tolist(), ev.shortlist.tolist(), res.matches[0].image_id))
            assert got[0] == got[1] and max(got[0][0]) > 0
    finally:
        faiss.omp_set_num_threads(before)
