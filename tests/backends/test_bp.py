"""Bipartite graph edit distance (Riesen & Bunke 2009) between point sets."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

from app.backends.bp import bp_distance, cost_matrix


def _set(seed: int, n: int = 40) -> np.ndarray:
    return np.random.default_rng(seed).uniform(0, 10, size=(n, 3))


def test_zero_for_identical_sets_in_any_order() -> None:
    u = _set(0)
    perm = np.random.default_rng(1).permutation(len(u))
    result = bp_distance(u, u[perm])
    assert result.distance == pytest.approx(0.0, abs=1e-12)
    assert len(result.substitutions) == len(u)
    np.testing.assert_array_equal(perm[result.substitutions[:, 1]], result.substitutions[:, 0])


def test_grows_with_perturbation() -> None:
    u = _set(2)
    rng = np.random.default_rng(3)
    noise = rng.normal(size=u.shape)
    dists = [bp_distance(u, u + s * noise, tau=5.0).distance for s in (0.0, 0.05, 0.2, 0.8)]
    assert dists[0] == 0.0
    assert all(b > a for a, b in zip(dists, dists[1:], strict=False))


def test_hand_checked_deletion_insertion_and_substitution() -> None:
    u = np.array([[0, 0, 0], [10, 0, 0]], float)
    v = np.array([[0.5, 0, 0]])
    result = bp_distance(u, v, tau=1.0)
    # substitute the near point (0.5) and delete the far one (1.0).
    assert result.distance == pytest.approx(1.5)
    np.testing.assert_array_equal(result.substitutions, [[0, 0]])
    np.testing.assert_array_equal(result.deleted, [1])
    # a pair farther than 2 tau is cheaper as a deletion plus an insertion.
    far = bp_distance(u[:1], np.array([[3.0, 0, 0]]), tau=1.0)
    assert far.distance == pytest.approx(2.0)
    assert len(far.substitutions) == 0
    assert bp_distance(np.zeros((0, 3)), v, tau=0.7).distance == pytest.approx(0.7)


def test_equals_the_reduced_rectangular_problem() -> None:
    # Independent check: the optimum of the square matrix equals n tau + m tau plus the best
    # matching of the pairs whose distance saves on a deletion and an insertion.
    u, v, tau = _set(4, 30), _set(5, 22), 1.5
    c = cdist(u, v) - 2 * tau
    c = np.minimum(c, 0.0)
    r, k = linear_sum_assignment(c)
    want = tau * (len(u) + len(v)) + c[r, k].sum()
    assert bp_distance(u, v, tau).distance == pytest.approx(want)
    assert cost_matrix(u, v, tau).shape == (52, 52)


def test_rejects_bad_tau() -> None:
    with pytest.raises(ValueError, match="tau"):
        bp_distance(_set(0), _set(1), tau=0.0)
