"""The first stage's codes: a PCA that keeps what ranks the references, and an inverted file of
product codes whose rescored answers match the exhaustive search, on seeded synthetic data."""

from __future__ import annotations

import faiss
import numpy as np
import pytest

from app.maps import global_index as gx


def _places(n: int, dim: int = 600, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(n, dim) references around n / 4 places, and one query per place (a fifth view)."""
    rng = np.random.default_rng(seed)
    centres = rng.standard_normal((n // 4, dim)).astype(np.float32)
    refs = np.repeat(centres, 4, axis=0) + 0.6 * rng.standard_normal((n, dim)).astype(np.float32)
    queries = centres + 0.6 * rng.standard_normal(centres.shape).astype(np.float32)
    return refs, queries


def test_joined_weighs_each_cue_alike() -> None:
    v = np.eye(1, 4, dtype=np.float32)
    h = np.eye(1, 3, dtype=np.float32)
    x = gx.joined(v, h)
    assert x.shape == (1, 7)
    assert np.isclose(np.linalg.norm(x), 1.0)
    assert np.isclose(np.linalg.norm(x[0, :4]), np.linalg.norm(x[0, 4:]))
    with pytest.raises(ValueError, match="VLAD or HOG"):
        gx.joined(None, np.zeros((1, 0), np.float32))


def test_projection_ranks_the_places_as_the_full_vectors_do() -> None:
    refs, queries = _places(800)
    proj = gx.train_projection(refs, dims=64)
    assert proj.axes.shape == (600, 64)
    codes, q = proj.encode(refs), proj.encode(queries)
    assert np.allclose(np.linalg.norm(codes, axis=1), 1.0, atol=1e-5)
    top = np.argsort(-(q @ codes.T), axis=1)[:, :4] // 4
    assert np.mean(top == np.arange(len(q))[:, None]) > 0.95
    again = gx.train_projection(refs, dims=64)
    assert np.array_equal(proj.axes, again.axes) and np.array_equal(proj.mean, again.mean)


def test_inverted_file_finds_what_the_exhaustive_search_finds(monkeypatch) -> None:
    refs, queries = _places(4000, dim=96, seed=1)
    proj = gx.train_projection(refs, dims=64)
    codes = proj.encode(refs)
    q = proj.encode(queries[:200])
    monkeypatch.setattr(gx, "FLAT_MAX", 1000)  # this size takes the inverted file
    ivf = gx.build_code_index(codes, seed=0)
    assert isinstance(ivf, faiss.IndexIVFPQ)
    store = codes.astype(np.float16)
    _, got = gx.search_codes(ivf, store, q, 4, np.zeros(0, np.int64))
    exact = np.argsort(-(q @ store.astype(np.float32).T), axis=1)[:, :4]
    hits = np.mean([len(np.intersect1d(a, e)) / 4 for a, e in zip(got, exact, strict=True)])
    assert hits >= 0.95  # the four views of each place: what the second stage needs
    # the same codes and seed give the same index, byte for byte
    again = gx.build_code_index(codes, seed=0)
    assert np.array_equal(faiss.serialize_index(ivf), faiss.serialize_index(again))


def test_search_skips_removed_rows_and_pads_past_the_end() -> None:
    refs, queries = _places(40, dim=32)
    codes = gx.train_projection(refs, dims=16).encode(refs)
    index = gx.build_code_index(codes)
    assert isinstance(index, faiss.IndexScalarQuantizer)
    store = codes.astype(np.float16)
    _, best = gx.search_codes(index, store, codes[:1], 3, np.zeros(0, np.int64))
    assert best[0, 0] == 0
    _, skipped = gx.search_codes(index, store, codes[:1], 3, np.array([0], np.int64))
    assert 0 not in skipped[0] and skipped[0, 0] >= 0
    _, padded = gx.search_codes(index, store, codes[:1], 50, np.zeros(0, np.int64))
    assert (padded[0, :40] >= 0).all() and (padded[0, 40:] == -1).all()
