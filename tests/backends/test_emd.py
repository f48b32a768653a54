"""EMD backend: Equation 1 of the seed paper on hand-made histograms."""

from __future__ import annotations

import numpy as np
import pytest

from app.backends.emd import EmdBackend, cumulative, emd_distances, grey_histogram
from app.errors import InvalidImage


def equation_1(a: np.ndarray, b: np.ndarray) -> float:
    """Direct double loop over Equation 1: sum_{i=1}^{T-1} | sum_{j<=i} (A_j - B_j) |."""
    t = len(a)
    total = 0.0
    for i in range(t - 1):
        partial = 0.0
        for j in range(i + 1):
            partial += a[j] - b[j]
        total += abs(partial)
    return total


def test_hand_checked_three_bins() -> None:
    # all mass moves one bin: distance 1; two bins: 2 (the ground distance of EMD).
    a = np.array([1.0, 0.0, 0.0])
    assert emd_distances(a, np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])) == pytest.approx(
        [1.0, 2.0]
    )
    half = np.array([[0.5, 0.0, 0.5]])
    assert emd_distances(a, half)[0] == pytest.approx(1.0)


def test_matches_direct_equation_1_on_random_histograms() -> None:
    rng = np.random.default_rng(3)
    hists = rng.random((6, 256))
    hists /= hists.sum(axis=1, keepdims=True)
    got = emd_distances(hists[0], hists)
    want = [equation_1(hists[0], h) for h in hists]
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12)


def test_zero_for_identical_and_symmetric() -> None:
    rng = np.random.default_rng(4)
    gray_a = rng.integers(0, 256, size=(40, 50), dtype=np.uint8)
    gray_b = np.clip(gray_a.astype(int) + 30, 0, 255).astype(np.uint8)
    ha, hb = grey_histogram(gray_a), grey_histogram(gray_b)
    assert ha.sum() == pytest.approx(1.0)
    assert emd_distances(ha, ha[None])[0] == 0.0
    d_ab = emd_distances(ha, hb[None])[0]
    d_ba = emd_distances(hb, ha[None])[0]
    assert d_ab > 0
    assert d_ab == pytest.approx(d_ba)
    # a pure brightness shift of s grey levels moves (almost) all mass s bins: about s.
    assert 20 < d_ab <= 30


def test_cumulative_drops_last_bin() -> None:
    h = np.array([[0.25, 0.25, 0.5]])
    np.testing.assert_allclose(cumulative(h), [[0.25, 0.5]])


@pytest.mark.parametrize(
    "bad", [np.zeros((0, 4), np.uint8), np.zeros((4, 4), np.float32), np.zeros(5, np.uint8)]
)
def test_rejects_bad_images(bad: np.ndarray) -> None:
    with pytest.raises(InvalidImage):
        grey_histogram(bad)


class _HistMap:
    """The part of a ReferenceMap the EMD backend reads: ids and histograms."""

    name = "hist-only"

    def __init__(self, hists: np.ndarray) -> None:
        self.image_ids = np.arange(10, 10 + len(hists), dtype=np.int64)
        self.histograms = hists.astype(np.float32)

    def row_of(self, image_ids: np.ndarray) -> np.ndarray:
        return np.asarray(image_ids, dtype=np.int64) - 10


def test_backend_scores_map_and_uploaded_images_alike() -> None:
    rng = np.random.default_rng(5)
    grays = [rng.integers(lo, lo + 80, size=(30, 30), dtype=np.uint8) for lo in (0, 60, 120, 170)]
    hists = np.stack([grey_histogram(g) for g in grays])
    scorer = EmdBackend().prepare(_HistMap(hists), reference_ids=np.array([11, 12, 13]))
    np.testing.assert_array_equal(scorer.reference_ids, [11, 12, 13])
    assert scorer.higher_is_better is False
    from_map = scorer.score_map_image(10)
    uploaded = scorer.score_image(grays[0])
    np.testing.assert_allclose(from_map, uploaded, atol=1e-6)
    # darker photos are closer to the darkest one.
    assert np.all(np.diff(from_map) > 0)
    assert scorer.score_map_image(12)[1] == pytest.approx(0.0, abs=1e-6)


def test_refuses_a_histogram_unlike_every_reference() -> None:
    """With the map's bounds in its meta, a photo whose histogram is close to one reference
    and far from the rest is accepted; a flat grey frame (as far from all) is refused."""
    rng = np.random.default_rng(6)
    grays = [rng.integers(lo, lo + 60, size=(30, 30), dtype=np.uint8) for lo in range(0, 200, 20)]
    hist_map = _HistMap(np.stack([grey_histogram(g) for g in grays]))
    hist_map.meta = {"calibration": {"backends": {"emd": {"refusal": {"limits": {
        "best": 5.0, "contrast": 0.3}}}}}}  # fmt: skip
    scorer = EmdBackend().prepare(hist_map)
    assert scorer.limits == {"best": 5.0, "contrast": 0.3}
    near = np.clip(grays[4].astype(int) + 2, 0, 255).astype(np.uint8)
    judged = scorer.judge_image(near)
    assert judged.verdict.ok, judged.verdict
    assert judged.verdict.evidence["best"] == pytest.approx(judged.scores.min())
    assert judged.verdict.evidence["best"] == pytest.approx(2.0, abs=0.1)  # a 2-level shift
    flat = scorer.judge_image(np.full((30, 30), 250, np.uint8))
    assert not flat.verdict.ok and "no reference photo" in flat.verdict.reason
    assert flat.verdict.evidence["best"] > 5.0
    # between two references: close enough in distance, but not clearly closer than the rest
    loose = EmdBackend().prepare(hist_map)
    object.__setattr__(loose, "limits", {"best": 100.0, "contrast": 0.05})
    between = loose.judge_image(np.clip(grays[4].astype(int) + 10, 0, 255).astype(np.uint8))
    assert not between.verdict.ok and "not clearly below" in between.verdict.reason
    # without calibration EMD has no floor: it never refuses
    hist_map.meta = {}
    assert EmdBackend().prepare(hist_map).judge_image(np.full((30, 30), 250, np.uint8)).verdict.ok


def test_leave_one_out_judging_ignores_the_photo_itself() -> None:
    rng = np.random.default_rng(7)
    grays = [rng.integers(lo, lo + 60, size=(30, 30), dtype=np.uint8) for lo in (0, 30, 60)]
    scorer = EmdBackend().prepare(_HistMap(np.stack([grey_histogram(g) for g in grays])))
    judged = scorer.judge_map_image(11, exclude=11)
    assert judged.scores[1] == np.inf and np.argmin(judged.scores) != 1
    assert judged.verdict.evidence["best"] > 0  # not its own zero distance
