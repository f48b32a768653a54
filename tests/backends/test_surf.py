"""SURF/FAISS voting: the ratio test per reference, full map vs subset, stored vs uploaded."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.backends.base import get_backend
from app.backends.surf import SurfBackend, SurfMatchConfig, ratio_votes
from app.errors import NotFound
from app.features import detect_and_describe
from app.maps.store import open_map


def test_ratio_votes_hand_checked() -> None:
    # Row 0: ref 0 has hits at 1 and 4 (sqrt ratio 0.5: vote); ref 1 one hit at 9, bounded by
    # the row's last distance 16 (ratio 0.75: vote); ref 2's only hit is the last one (ratio
    # 1: no vote). Row 1: ref 1 hits at 1.0 and 1.2 (ratio 0.91: no vote); the -1 neighbour
    # belongs to no reference; ref 0's single hit is the last (no vote).
    dist = np.array([[1.0, 4.0, 9.0, 16.0], [1.0, 1.2, 2.0, 100.0]], np.float32)
    owner = np.array([[0, 0, 1, 2], [1, 1, -1, 0]], np.int64)
    votes = ratio_votes(dist, owner, 3, ratio=0.8)
    assert votes.tolist() == [1, 1, 0]
    # A looser ratio lets row 1's ref 1 through (1.0 < 0.95^2 * 1.2 = 1.083).
    assert ratio_votes(dist, owner, 3, ratio=0.95).tolist() == [1, 2, 0]


def test_ratio_votes_counts_each_descriptor_once_per_reference() -> None:
    dist = np.array([[1.0, 10.0, 11.0, 12.0]], np.float32)
    owner = np.array([[0, 0, 0, 0]], np.int64)
    assert ratio_votes(dist, owner, 1, ratio=0.8).tolist() == [1]


def test_ratio_votes_empty() -> None:
    votes = ratio_votes(np.zeros((0, 4), np.float32), np.zeros((0, 4), np.int64), 5, 0.8)
    assert votes.shape == (5,) and votes.sum() == 0


@pytest.mark.parametrize(
    "kwargs",
    [
        {"ratio": 0.0},
        {"ratio": 1.0},
        {"knn": 1},
        {"max_query_descriptors": 0},
        {"max_query_descriptors": 2.5},
        {"max_query_descriptors": True},
    ],
)
def test_config_validation(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        SurfMatchConfig(**kwargs)


def test_registry_gives_surf() -> None:
    assert isinstance(get_backend("surf"), SurfBackend)
    assert get_backend("surf").higher_is_better


def test_own_photo_is_best_and_neighbours_follow(small_map_dir: Path) -> None:
    ref_map = open_map(small_map_dir)
    scorer = SurfBackend().prepare(ref_map)
    assert np.array_equal(scorer.reference_ids, ref_map.image_ids)
    for row in (3, len(ref_map.image_ids) // 2):
        image_id = int(ref_map.image_ids[row])
        scores = scorer.score_map_image(image_id)
        assert scores.shape == (len(ref_map.image_ids),)
        assert int(np.argmax(scores)) == row


def test_subset_of_even_references_ranks_a_neighbour_first(small_map_dir: Path) -> None:
    """The paper's protocol: an odd photo's best even reference is its neighbour i +- 1."""
    ref_map = open_map(small_map_dir)
    seq = np.array([ref_map.image(int(i)).sequence for i in ref_map.image_ids])
    even = ref_map.image_ids[seq % 2 == 0]
    scorer = SurfBackend().prepare(ref_map, even)
    assert np.array_equal(np.sort(scorer.reference_ids), np.sort(even))
    ref_seq = np.array([ref_map.image(int(i)).sequence for i in scorer.reference_ids])
    odd = ref_map.image_ids[seq % 2 == 1]
    hits = 0
    for q in odd:
        best = ref_seq[int(np.argmax(scorer.score_map_image(int(q))))]
        hits += abs(int(best) - ref_map.image(int(q)).sequence) <= 1
    assert hits >= 0.8 * len(odd)


def test_subset_with_every_reference_equals_full_map(small_map_dir: Path) -> None:
    ref_map = open_map(small_map_dir)
    full = SurfBackend().prepare(ref_map)
    subset = SurfBackend().prepare(ref_map, ref_map.image_ids[::-1])  # order is normalised
    image_id = int(ref_map.image_ids[5])
    assert np.array_equal(subset.reference_ids, full.reference_ids)
    # the subset searches exactly, the full map its HNSW graph: a vote may differ
    got, want = subset.score_map_image(image_id), full.score_map_image(image_id)
    assert np.argmax(got) == np.argmax(want)
    np.testing.assert_allclose(got, want, rtol=0.01, atol=1)


def test_uploaded_photo_scores_like_its_features(small_map_dir: Path) -> None:
    ref_map = open_map(small_map_dir)
    scorer = SurfBackend().prepare(ref_map)
    rec = ref_map.image(int(ref_map.image_ids[7]))
    gray = cv2.imread(str(small_map_dir / "images" / rec.name), cv2.IMREAD_GRAYSCALE)
    assert gray is not None
    by_image = scorer.score_image(gray)
    by_features = scorer.score_features(detect_and_describe(gray, ref_map.config))
    np.testing.assert_array_equal(by_image, by_features)
    assert int(np.argmax(by_image)) == 7


def test_unknown_reference_id_is_not_found(small_map_dir: Path) -> None:
    ref_map = open_map(small_map_dir)
    with pytest.raises(NotFound):
        SurfBackend().prepare(ref_map, np.array([10**9]))


def test_empty_query_scores_zero(small_map_dir: Path) -> None:
    ref_map = open_map(small_map_dir)
    scorer = SurfBackend().prepare(ref_map)
    flat = np.full((120, 160), 128, np.uint8)
    assert scorer.score_image(flat).sum() == 0


def test_only_the_strongest_query_descriptors_are_searched(small_map_dir: Path) -> None:
    """The cap searches the first N descriptors (strongest first): the votes equal those of
    uncapped scoring of features truncated to N, and no more than N votes per reference."""
    ref_map = open_map(small_map_dir)
    features = ref_map.features(int(ref_map.image_ids[4]))
    n = len(features.descriptors)
    assert n > 60
    capped = SurfBackend(SurfMatchConfig(max_query_descriptors=60)).prepare(ref_map)
    uncapped = SurfBackend(SurfMatchConfig(max_query_descriptors=None)).prepare(ref_map)
    truncated = dataclasses.replace(
        features,
        **{
            f.name: getattr(features, f.name)[:60]
            for f in dataclasses.fields(features)
            if isinstance(getattr(features, f.name), np.ndarray)
            and len(getattr(features, f.name)) == n
        },
    )
    votes = capped.score_features(features)
    np.testing.assert_array_equal(votes, uncapped.score_features(truncated))
    assert votes.max() <= 60 < uncapped.score_features(features).max()
    assert int(np.argmax(votes)) == 4


def test_searched_query_rows_are_capped(small_map_dir: Path) -> None:
    ref_map = open_map(small_map_dir)
    scorer = SurfBackend(SurfMatchConfig(max_query_descriptors=25)).prepare(ref_map)
    seen: list[int] = []
    search = scorer._search

    def counting(desc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        seen.append(len(desc))
        return search(desc)

    scorer._search = counting  # type: ignore[method-assign]
    scorer.score_map_image(int(ref_map.image_ids[2]))
    assert seen == [25]


def test_query_extraction_describes_only_the_searched_keypoints(small_map_dir: Path) -> None:
    """Extracting with the capped config gives exactly the first rows of a full extraction,
    so the search sees the same descriptors and the votes are equal."""
    ref_map = open_map(small_map_dir)
    scorer = SurfBackend(SurfMatchConfig(max_query_descriptors=50)).prepare(ref_map)
    config = scorer.query_surf_config()
    assert config.max_keypoints == 50
    rec = ref_map.image(int(ref_map.image_ids[9]))
    gray = cv2.imread(str(small_map_dir / "images" / rec.name), cv2.IMREAD_GRAYSCALE)
    assert gray is not None
    full = detect_and_describe(gray, ref_map.config)
    capped = detect_and_describe(gray, config)
    assert len(full.descriptors) > 50 == len(capped.descriptors)
    np.testing.assert_array_equal(capped.descriptors, full.descriptors[:50])
    np.testing.assert_array_equal(capped.xy, full.xy[:50])
    np.testing.assert_array_equal(scorer.score_features(full), scorer.score_image(gray))
    loose = SurfBackend(SurfMatchConfig(max_query_descriptors=None)).prepare(ref_map)
    assert loose.query_surf_config() == ref_map.config
