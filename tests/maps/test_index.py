"""FAISS helpers: exact vs approximate search on seeded data, exclusion, merging."""

from __future__ import annotations

import numpy as np
import pytest

from app.maps import index as fx


def _clustered(n: int, d: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    centres = rng.normal(size=(64, d))
    x = centres[rng.integers(0, 64, n)] + 0.3 * rng.normal(size=(n, d))
    return (x / np.linalg.norm(x, axis=1, keepdims=True)).astype(np.float32)


def test_flat_is_exact() -> None:
    x = _clustered(2000, 16, 0)
    q = _clustered(50, 16, 1)
    dist, ids = fx.search(fx.build_index(x, np.arange(2000), fx.IndexSpec("flat")), q, 3)
    full = ((q[:, None, :] - x[None]) ** 2).sum(-1)
    np.testing.assert_array_equal(ids[:, 0], full.argmin(1))
    np.testing.assert_allclose(dist[:, 0], full.min(1), rtol=1e-4, atol=1e-5)


def test_ivf_recall_against_exact() -> None:
    x = _clustered(20000, 32, 2)
    q = _clustered(300, 32, 3)
    ids = np.arange(len(x))
    exact = fx.search(fx.build_index(x, ids, fx.IndexSpec("flat")), q, 2)[1]
    low = fx.build_index(x, ids, fx.IndexSpec("ivf", nlist=256, nprobe=1))
    high = fx.build_index(x, ids, fx.IndexSpec("ivf", nlist=256, nprobe=32))
    r_low = fx.recall_at_k(fx.search(low, q, 2)[1], exact)
    r_high = fx.recall_at_k(fx.search(high, q, 2)[1], exact)
    assert r_high > 0.9 and r_high >= r_low


def test_hnsw_recall_exclusion_and_growth() -> None:
    x = _clustered(6000, 12, 6)
    q = _clustered(200, 12, 7)
    ids = np.arange(len(x))
    exact = fx.build_index(x, ids, fx.IndexSpec("flat"))
    spec = fx.IndexSpec("hnsw", m=16, ef_search=64)
    h = fx.build_index(x[:5000], ids[:5000], spec)
    grown = fx.extend_index(h, x[5000:], ids[5000:])
    assert h.ntotal == 5000 and grown.ntotal == 6000
    skip = np.arange(0, 6000, 3)
    truth = fx.search(exact, q, 2, skip)[1]
    got = fx.search(grown, q, 2, skip)[1]
    assert not np.isin(got, skip).any()
    assert fx.recall_at_k(got, truth) > 0.9
    with pytest.raises(ValueError, match="consecutive ids"):
        fx.extend_index(h, x[:2], np.array([7, 8]))


def test_exclusion_and_merge() -> None:
    x = _clustered(500, 8, 4)
    index = fx.build_index(x, np.arange(500), fx.IndexSpec("flat"))
    dist, ids = fx.search(index, x[:10], 1, exclude=np.arange(10))
    assert not np.isin(ids, np.arange(10)).any()
    delta = fx.build_index(x[:10], np.arange(500, 510), fx.IndexSpec("flat"))
    md, mi = fx.merge_knn(
        fx.search(index, x[:10], 2, np.arange(10)), fx.search(delta, x[:10], 2), 2
    )
    np.testing.assert_array_equal(mi[:, 0], np.arange(500, 510))
    assert np.all(md[:, 0] <= md[:, 1])
    # fewer than k vectors: -1 ids come last
    _, few = fx.search(delta, x[:1], 20)
    assert (few[0, 10:] == -1).all() and (few[0, :10] >= 500).all()


def test_extend_does_not_mutate_original() -> None:
    x = _clustered(1000, 8, 5)
    base = fx.build_index(x[:800], np.arange(800), fx.IndexSpec("ivf", nlist=16, nprobe=16))
    grown = fx.extend_index(base, x[800:], np.arange(800, 1000))
    assert base.ntotal == 800 and grown.ntotal == 1000
    assert fx.search(grown, x[900:901], 1)[1][0, 0] == 900


def test_choose_spec() -> None:
    assert fx.choose_spec(fx.ANN_THRESHOLD - 1).kind == "flat"
    assert fx.choose_spec(fx.ANN_THRESHOLD).kind == "hnsw"
    assert fx.choose_spec(20_000).kind == "hnsw"  # a 20-photo map: exact search is too slow
    assert fx.choose_spec(480_000).kind == "hnsw"
    ivf = fx.choose_spec(480_000, "ivf")
    assert ivf.kind == "ivf" and ivf.nlist & (ivf.nlist - 1) == 0 and ivf.nprobe > 0
    with pytest.raises(ValueError, match="valid kinds: auto, flat, hnsw, ivf"):
        fx.choose_spec(10, "lsh")


def test_hnsw_build_reports_the_nodes_linked_while_it_runs(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(fx, "PROGRESS_POLL_S", 0.005)
    x = _clustered(30000, 12, 8)
    q = _clustered(300, 12, 9)
    seen: list[tuple[int, int]] = []
    spec = fx.IndexSpec("hnsw", m=16, ef_search=128)
    index = fx.build_index(x, np.arange(len(x)), spec, progress=lambda d, t: seen.append((d, t)))
    assert index.ntotal == len(x) and seen[-1] == (len(x), len(x))
    done = [d for d, _ in seen]
    assert len(seen) >= 3 and done == sorted(done) and 0 < done[-2] < len(x)  # counts rose
    exact = fx.search(fx.build_index(x, np.arange(len(x)), fx.IndexSpec("flat")), q, 2)[1]
    quiet = fx.build_index(x, np.arange(len(x)), spec)
    recall = fx.recall_at_k(fx.search(index, q, 2)[1], exact)
    assert recall > 0.75 and recall >= fx.recall_at_k(fx.search(quiet, q, 2)[1], exact) - 0.02
