"""The delta's index: exact for a few added photos, an HNSW graph extended write by write for a
whole added round, in global descriptor ids either way."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np

from app.maps import index as fx
from app.maps.delta_index import EXACT_MAX, delta_index

DIM = 64
HNSW = fx.IndexSpec("hnsw", m=16, ef_search=8)


def _photos(n: int, per: int, seed: int) -> list[tuple[int, Any]]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        d = rng.normal(size=(per, DIM)).astype(np.float32)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        out.append((100 + i, SimpleNamespace(xy=np.zeros((per, 2)), descriptors=d)))
    return out


def _queries(delta: list[tuple[int, Any]], seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Noisy copies of every 7th delta descriptor and their row in the delta."""
    desc = np.concatenate([f.descriptors for _, f in delta])
    rows = np.arange(0, len(desc), 7)
    rng = np.random.default_rng(seed)
    q = desc[rows] + rng.normal(0, 0.03, (len(rows), DIM)).astype(np.float32)
    return q.astype(np.float32), rows


def test_few_added_photos_are_searched_exactly() -> None:
    delta = _photos(3, 500, 0)
    di = delta_index(delta, 1000, DIM, HNSW)
    assert di is not None and not di.approximate
    q, rows = _queries(delta, 1)
    _, ids = di.search(q, 2, np.zeros(0, np.int64), None)
    np.testing.assert_array_equal(ids[:, 0], rows + 1000)
    assert delta_index([], 1000, DIM, HNSW) is None


def test_a_large_delta_is_an_hnsw_graph_in_global_ids() -> None:
    delta = _photos(12, 500, 2)
    assert sum(len(f.xy) for _, f in delta) > EXACT_MAX
    di = delta_index(delta, 1000, DIM, HNSW)
    assert di is not None and di.approximate and di.index.ntotal == 6000
    q, rows = _queries(delta, 3)
    _, ids = di.search(q, 4, np.zeros(0, np.int64), 16)
    assert np.mean(ids[:, 0] == rows + 1000) > 0.95
    # removed descriptors (global ids) are never answered
    gone = rows[:50] + 1000
    _, ids = di.search(q, 4, np.concatenate([np.arange(10), gone]), 16)
    assert not np.isin(ids, gone).any()
    # on an exact map the delta stays exact however large
    flat = delta_index(delta, 1000, DIM, fx.IndexSpec("flat"))
    assert flat is not None and not flat.approximate


def test_each_write_extends_a_copy_of_the_parents_graph() -> None:
    delta = _photos(14, 500, 4)
    parent = delta_index(delta[:12], 1000, DIM, HNSW)
    assert parent is not None and parent.approximate
    child = delta_index(delta, 1000, DIM, HNSW, parent)
    assert child is not None and child.index is not parent.index
    assert parent.index.ntotal == 6000 and child.index.ntotal == 7000  # the parent untouched
    q, rows = _queries(delta, 5)
    _, ids = child.search(q, 4, np.zeros(0, np.int64), 16)
    assert np.mean(ids[:, 0] == rows + 1000) > 0.95
    # no new photo (a meta change, a removal): the same graph, shared
    assert delta_index(delta, 1000, DIM, HNSW, child) is child
    # another base (after a compaction) or another order: built afresh, still right
    other = delta_index(delta[1:], 500, DIM, HNSW, parent)
    assert other is not None and other.index.ntotal == 6500
    q, rows = _queries(delta[1:], 6)
    _, ids = other.search(q, 4, np.zeros(0, np.int64), 16)
    assert np.mean(ids[:, 0] == rows + 500) > 0.95


def test_a_round_added_to_an_hnsw_map_is_searched_through_its_own_graph(
    small_scene_dir: Any, tmp_path: Any
) -> None:
    """Photos added one by one (the admin API's path) past EXACT_MAX descriptors: the delta
    becomes a graph, each snapshot extends its parent's, and every added photo's descriptors
    find that photo."""
    import cv2

    from app.describe.config import ExtractConfig
    from app.maps.build import build_map
    from app.maps.importers import load_source
    from app.maps.store import open_map
    from app.maps.writer import MapWriter

    src = load_source(small_scene_dir, "paper-mat")
    build_map(src, tmp_path / "map", ExtractConfig(), workers=2, index_kind="hnsw")
    writer = MapWriter(tmp_path / "map")
    photos = sorted((small_scene_dir / "images").glob("*.png"))[:24]
    added, graphs = [], []
    for n, p in enumerate(photos):
        gray = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        snap = writer.add(gray, (100.0 + n, 0.0, 0.0), name=f"r1-{n}.png", round=1)
        added.append(max(int(i) for i in snap.image_ids))  # ids grow: the new photo
        graphs.append(snap._delta_index)
        if snap.info()["added_since_base"] < len(added):
            break  # compacted: the test's premise is gone
    delta = graphs[-1]
    writer.set_meta("note", "a write without photos")
    assert writer.snapshot._delta_index is delta  # shared, not copied
    assert delta is not None and delta.approximate and delta.count > EXACT_MAX
    first = next(g for g in graphs if g is not None and g.approximate)
    assert first.index.ntotal < delta.index.ntotal  # the earlier snapshot's graph untouched
    m = open_map(tmp_path / "map")  # from disk: the same delta, built in one go
    assert m._delta_index is not None and m._delta_index.approximate
    for snap in (writer.snapshot, m):
        for image_id in added[-3:]:
            q, _ = snap.descriptor_block(np.array([image_id]))
            _, ids = snap.search(q, 2, 16)
            hit = np.asarray(snap.desc_image)[ids[:, 0]]
            assert np.mean(hit == image_id) > 0.9
