"""ICP-BP backend on a synthetic ring of photos around a cylindrical wall of 3D points."""

from __future__ import annotations

import numpy as np
import pytest

from app.backends.icp_bp import IcpBpBackend, IcpBpConfig, uncomparable_score
from app.backends.salient import algorithm1
from app.errors import BackendUnavailable, NotFound


class RingMap:
    """The part of a ReferenceMap that ICP-BP reads: ids, 3D points, who observes which.

    n_photos cameras on a circle of radius 20 around a cylinder (radius 8, height 10) of
    random points, photo k at azimuth 3k degrees; a photo observes the points whose azimuth is
    within 30 degrees of its own.
    """

    name = "ring"

    def __init__(self, n_photos: int = 40, n_points: int = 4000, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        az = rng.uniform(0, 2 * np.pi, n_points)
        z = rng.uniform(0, 10, n_points)
        self.points3d = np.stack([8 * np.cos(az), 8 * np.sin(az), z], axis=1)
        self.point_descriptors = None
        self.image_ids = np.arange(100, 100 + n_photos, dtype=np.int64)
        cam_az = np.deg2rad(3.0 * np.arange(n_photos))
        self.positions = np.stack([20 * np.cos(cam_az), 20 * np.sin(cam_az), np.ones(n_photos)], 1)
        gap = np.abs(np.angle(np.exp(1j * (az[None, :] - cam_az[:, None]))))
        self._observed = [np.flatnonzero(g < np.deg2rad(30)) for g in gap]

    def row_of(self, image_ids: np.ndarray) -> np.ndarray:
        rows = np.asarray(image_ids, dtype=np.int64) - 100
        if np.any((rows < 0) | (rows >= len(self.image_ids))):
            raise NotFound("unknown image id")
        return rows

    def observed_points(self, image_id: int) -> np.ndarray:
        return self._observed[int(self.row_of(np.array([image_id]))[0])]


@pytest.fixture(scope="module")
def ring() -> RingMap:
    return RingMap()


def test_best_reference_is_a_neighbour(ring: RingMap) -> None:
    refs = ring.image_ids[1::2]  # the paper's protocol: photo k+1 is the neighbour of k
    scorer = IcpBpBackend().prepare(ring, refs)
    np.testing.assert_array_equal(scorer.reference_ids, refs)
    assert scorer.higher_is_better is False
    hits = 0
    queries = ring.image_ids[0::2]
    for qid in queries:
        scores = scorer.score_map_image(int(qid))
        assert scores.shape == (len(refs),) and scores.dtype == np.float64
        best = refs[np.argmin(scores)]
        hits += abs(int(best) - int(qid)) == 1
    assert hits >= 0.9 * len(queries)


def test_scores_grow_with_viewpoint_change(ring: RingMap) -> None:
    scorer = IcpBpBackend().prepare(ring)
    scores = scorer.score_map_image(110)  # against every photo, itself included
    assert scores[10] == pytest.approx(0.0, abs=1e-9)
    # photos 1, 4 and 12 steps away (3, 12, 36 degrees) are farther and farther.
    assert scores[10] < scores[11] < scores[14] < scores[22]


def test_salient_sets_respect_spacing_and_cap(ring: RingMap) -> None:
    cfg = IcpBpConfig(spacing=0.8, max_points=30)
    scorer = IcpBpBackend(cfg).prepare(ring)
    for pts in scorer.ref_sets.points:
        assert 3 <= len(pts) <= 30
        d = np.linalg.norm(pts[:, None] - pts[None], axis=2) + np.eye(len(pts)) * 1e9
        assert d.min() >= 0.8
    # neighbouring photos keep shared points (the cap keeps one global order of points).
    a, b = (set(map(tuple, s)) for s in scorer.ref_sets.points[:2])
    assert len(a & b) >= 10


def test_map_without_points_is_unavailable(ring: RingMap) -> None:
    class NoPoints(RingMap):
        pass

    bare = NoPoints(n_photos=4, n_points=10)
    bare.points3d = None
    with pytest.raises(BackendUnavailable, match="no 3D points"):
        IcpBpBackend().prepare(bare)
    with pytest.raises(NotFound):
        IcpBpBackend().prepare(ring).score_map_image(7)


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="max_points"):
        IcpBpConfig(max_points=2)
    with pytest.raises(ValueError, match="spacing"):
        IcpBpConfig(spacing=-1)


def test_a_set_too_small_to_align_never_wins(ring: RingMap) -> None:
    """A reference observing fewer than 3 points used to score tau * n (its deletions), which
    beat real references; now it scores worse than any real comparison."""

    class Sparse(RingMap):
        def observed_points(self, image_id: int) -> np.ndarray:
            if image_id == 111:
                return np.zeros(0, np.int64)
            return super().observed_points(image_id)

    sparse = Sparse()
    scorer = IcpBpBackend().prepare(sparse)
    scores = scorer.score_map_image(110)
    tau = scorer.config.deletion_cost
    n = len(scorer.query_set(sparse.observed_points(110))[0])
    worst = uncomparable_score(n, scorer.ref_sets, tau)
    assert scores[11] == worst
    assert worst > tau * (n + scorer.ref_sets.largest)  # above any real distance
    assert np.all(np.delete(scores, 11) < worst)
    # and a query with no salient point compares with nothing: every score is that bound
    empty = scorer.score_map_image(111)
    assert np.all(empty == empty[0])


def test_algorithm1_variant_uses_the_norm_rule(ring: RingMap) -> None:
    cfg = IcpBpConfig(salient="algorithm1")
    scorer = IcpBpBackend(cfg).prepare(ring)
    np.testing.assert_array_equal(np.flatnonzero(scorer.salient), algorithm1(ring.points3d, 0.6))
    # the ring's points have norms in [8, 12.8]: at most 9 salient points in the whole map
    assert scorer.salient.sum() <= 9
    thin = IcpBpBackend().prepare(ring)
    assert thin.salient.sum() > 20 * scorer.salient.sum()


def test_uncapped_sets(ring: RingMap) -> None:
    capped = IcpBpBackend(IcpBpConfig(spacing=0.8, max_points=30)).prepare(ring)
    free = IcpBpBackend(IcpBpConfig(spacing=0.8, max_points=None)).prepare(ring)
    sizes = [len(p) for p in free.ref_sets.points]
    assert max(sizes) > 30 and [len(f) for f in free.ref_sets.full] == sizes
    assert max(len(p) for p in capped.ref_sets.points) == 30


def test_variant_config_validation() -> None:
    with pytest.raises(ValueError, match="salient"):
        IcpBpConfig(salient="random")
    with pytest.raises(ValueError, match="min_points"):
        IcpBpConfig(min_points=2)
    with pytest.raises(ValueError, match="max_points"):
        IcpBpConfig(max_points=4, min_points=5)
