"""The localize core: top-k matches, the paper's averages, the calibrated estimate, refusals."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from app.localize import (
    MAX_AVERAGE,
    average_method,
    calibrate_average_selection,
    localize,
    rank,
    top_averages,
)
from app.maps.store import open_map


def _photo(map_dir: Path, name: str) -> np.ndarray:
    gray = cv2.imread(str(map_dir / "images" / name), cv2.IMREAD_GRAYSCALE)
    assert gray is not None
    return gray


def test_top_averages_hand_checked() -> None:
    pos = np.array([[0.0, 0, 0], [2, 0, 0], [4, 2, 0], [6, 2, 4], [100, 100, 100]])
    scores = np.array([10.0, 8, 6, 4, 2])
    avgs = top_averages(pos, scores)
    assert [a.n for a in avgs] == [1, 2, 3, 4]
    np.testing.assert_allclose(avgs[1].position, [1, 0, 0])
    np.testing.assert_allclose(avgs[3].position, [3, 1, 1])
    assert avgs[2].score == pytest.approx(8.0)
    assert len(top_averages(pos[:2], scores[:2])) == 2


def test_rank_orders_by_score_and_direction() -> None:
    s = np.array([3.0, 9.0, 1.0, 9.0])
    assert rank(s, True, 3).tolist() == [1, 3, 0]  # ties keep map order
    assert rank(s, False, 2).tolist() == [2, 0]
    assert rank(s, True, 10).tolist() == [1, 3, 0, 2]


def test_localize_a_map_photo(small_map_dir: Path) -> None:
    ref_map = open_map(small_map_dir)
    rec = ref_map.image(int(ref_map.image_ids[11]))
    result = localize(ref_map, _photo(small_map_dir, rec.name), k=6)
    assert result.localized and result.reason is None
    assert [m.rank for m in result.matches] == [1, 2, 3, 4, 5, 6]
    assert result.matches[0].image_id == rec.id
    # recognition's order: the verified winner, then the other verified references by their
    # two-view inliers; each keeps its raw votes as score and gets a confidence
    ev = result.evidence
    assert ev is not None and ev.reference_ids[ev.winner] == rec.id
    two_view = dict(zip(ev.shortlisted_ids.tolist(), ev.inliers.tolist(), strict=True))
    assert ev.shortlisted_scores.shape == ev.inliers.shape == (len(ev.shortlist),)
    np.testing.assert_allclose(
        ev.shortlisted_positions[0], ref_map.image(int(ev.shortlisted_ids[0])).position
    )
    counts = [two_view[m.image_id] for m in result.matches[1:]]
    assert counts == sorted(counts, reverse=True)
    row = {int(i): n for n, i in enumerate(ev.reference_ids)}
    assert all(m.score == ev.votes[row[m.image_id]] for m in result.matches)
    top = result.matches[0].confidence
    assert top is not None and 0.5 < top <= 1.0
    assert all(m.confidence is None or 0.0 <= m.confidence <= 1.0 for m in result.matches)
    assert [a.n for a in result.averages] == [1, 2, 3, 4]
    top2 = np.mean([m.position for m in result.matches[:2]], axis=0)
    np.testing.assert_allclose(result.averages[1].position, top2)
    selected = ref_map.meta["average_selection"]["n"]
    assert result.estimate is not None
    assert result.estimate.n == selected
    assert result.estimate.method == average_method(selected)
    np.testing.assert_allclose(result.estimate.position, result.averages[selected - 1].position)
    assert result.timings.features_ms > 0 and result.timings.search_ms > 0
    assert result.n_features > 100


def test_k_bounds_the_averages(small_map_dir: Path) -> None:
    ref_map = open_map(small_map_dir)
    rec = ref_map.image(int(ref_map.image_ids[20]))
    result = localize(ref_map, _photo(small_map_dir, rec.name), k=1)
    assert len(result.matches) == 1 and len(result.averages) == 1
    assert result.estimate is not None and result.estimate.n == 1
    with pytest.raises(ValueError):
        localize(ref_map, _photo(small_map_dir, rec.name), k=0)


def test_flat_photo_is_refused_for_too_few_features(small_map_dir: Path) -> None:
    ref_map = open_map(small_map_dir)
    result = localize(ref_map, np.full((240, 320), 90, np.uint8))
    assert not result.localized
    assert result.estimate is None and result.averages == () and result.matches == ()
    assert result.reason is not None and "too few features" in result.reason


def test_unrelated_photo_is_refused_as_unverified(small_map_dir: Path) -> None:
    """Seeded blobs share no structure with the scene: no reference verifies geometrically."""
    ref_map = open_map(small_map_dir)
    rng = np.random.default_rng(3)
    img = np.zeros((240, 320), np.uint8)
    for _ in range(120):
        x, y = rng.integers(10, 310), rng.integers(10, 230)
        cv2.circle(img, (int(x), int(y)), int(rng.integers(2, 9)), int(rng.integers(60, 255)), -1)
    result = localize(ref_map, img, min_matches=12, min_features=5)
    assert result.n_features >= 5
    assert not result.localized, result.matches[0].score
    assert result.reason is not None and "place the map does not cover" in result.reason
    assert result.estimate is None and result.averages == ()
    assert result.matches and all((m.confidence or 0.0) < 0.5 for m in result.matches)


def test_unknown_backend_is_a_value_error(small_map_dir: Path) -> None:
    ref_map = open_map(small_map_dir)
    with pytest.raises(ValueError, match="valid backends"):
        localize(ref_map, np.zeros((50, 50), np.uint8), backend="sift")


def test_calibration_counts_match_a_direct_computation(small_map_dir: Path) -> None:
    """Table 6 on odd queries vs even references, recomputed here from the votes."""
    from app.backends.surf import SurfBackend

    ref_map = open_map(small_map_dir)
    sel = calibrate_average_selection(ref_map)
    assert sel["protocol"] == "odd-even"
    seq = np.array([ref_map.image(int(i)).sequence for i in ref_map.image_ids])
    odd, even = ref_map.image_ids[seq % 2 == 1], ref_map.image_ids[seq % 2 == 0]
    assert sel["n_queries"] == len(odd) == sum(sel["counts"])
    scorer = SurfBackend().prepare(ref_map, even)
    counts = [0] * MAX_AVERAGE
    for q in odd:
        top = np.argsort(-scorer.score_map_image(int(q)), kind="stable")[:MAX_AVERAGE]
        pos = np.array([ref_map.image(int(scorer.reference_ids[t])).position for t in top])
        truth = ref_map.image(int(q)).position
        errors = [np.linalg.norm(pos[:n].mean(axis=0) - truth) for n in range(1, 5)]
        counts[int(np.argmin(errors))] += 1
    assert sel["counts"] == counts
    assert sel["n"] == int(np.argmax(counts)) + 1
    assert ref_map.meta["average_selection"] == sel  # what the map builder stored
