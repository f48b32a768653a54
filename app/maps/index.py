"""FAISS indexes over reference descriptors: exact for small maps, IVF for large ones.

Exact search is ``IndexIDMap(IndexFlatL2)`` with the global descriptor ids as FAISS ids. Past
``ANN_THRESHOLD`` descriptors an HNSW graph (Malkov & Yashunin 2018) is used by default; an
``IndexIVFFlat`` (k-means coarse quantizer, Jegou et al. 2011) can be chosen instead. Their
recall against exact search is measured by ``recall_at_k`` (``python -m app bench map``):
HNSW reaches IVF's recall in a fraction of its time, and efSearch=8 is the default because
voting over many descriptors reaches the paper protocol's accuracy with it, for less search
than 16 (docs/design-figures.md, "Indexes").
Distances are squared L2 throughout, the quantity SURF matching thresholds (Bay et al. 2008).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import faiss
import numpy as np

from app.errors import MapError
from app.maps.index_vectors import stored_vectors as stored_vectors  # re-exported

# Descriptors below which exact search is used. A query searches ~1000 descriptors (k = 16):
# exact search grows with the map, HNSW barely, and around 2k map descriptors the graph
# becomes the faster (docs/design-figures.md, "Indexes").
ANN_THRESHOLD = 2_000
DEFAULT_NPROBE = 8
HNSW_M = 16
# Graph quality at build time: 100 instead of 40 lifts recall@2 for the same search time, for
# a longer build (docs/design-figures.md, "Indexes").
HNSW_EF_CONSTRUCTION = 100
HNSW_EF_SEARCH = 8
PROGRESS_POLL_S = 0.5  # how often a long HNSW build reports its progress

# FAISS's exact search (IndexFlatL2, faiss.knn) computes distances one pair at a time for
# fewer queries than this, and as one matrix product (BLAS) from it on. FAISS 1.16's own
# default (128,000) keeps a photo's 1,000 descriptors on the first path, 2-3x slower on one
# core here than the product against a shortlist's 12k descriptors (`python -m app bench
# knn`); 20 was FAISS's default before. Set once for the process, on import.
EXACT_BLAS_FROM = 20
faiss.cvar.distance_compute_blas_threshold = EXACT_BLAS_FROM


@dataclass(frozen=True)
class IndexSpec:
    """Which FAISS index a generation uses; stored in the manifest."""

    kind: str  # "flat" | "ivf" | "hnsw"
    nlist: int = 0  # ivf: number of lists
    nprobe: int = 0  # ivf: lists visited per query
    m: int = 0  # hnsw: links per node
    ef_search: int = 0  # hnsw: candidate list size per query
    dims: int = 0  # two-stage: length of a reference's code (app.maps.global_index)
    seed: int = 0  # of every training the build does (k-means of VLAD and IVF, PQ)

    def to_json(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "nlist": self.nlist,
            "nprobe": self.nprobe,
            "m": self.m,
            "ef_search": self.ef_search,
            "dims": self.dims,
            "seed": self.seed,
        }

    @staticmethod
    def from_json(d: dict[str, Any]) -> IndexSpec:
        return IndexSpec(
            str(d["kind"]),
            int(d.get("nlist", 0)),
            int(d.get("nprobe", 0)),
            int(d.get("m", 0)),
            int(d.get("ef_search", 0)),
            int(d.get("dims", 0)),
            int(d.get("seed", 0)),
        )


TWO_STAGE = "two-stage"
KINDS = ("auto", "flat", "hnsw", "ivf", TWO_STAGE)
# Descriptors from which ``auto`` builds a two-stage map: a whole-image code per reference
# searched first, then the local features of its shortlist read from storage
# (app.maps.global_index). Below, one k-NN over every local descriptor (HNSW, ~260 bytes a
# descriptor in memory) pays: it votes over every reference. 1M descriptors (about 1,000
# photos) hold ~260 MB in that graph (docs/scale.md).
TWO_STAGE_FROM = 1_000_000
# Kinds that store every vector as it is, in id order (``stored_vectors`` reads them back);
# IVF groups them by list.
VECTOR_KINDS = ("flat", "hnsw")


def choose_spec(n: int, kind: str = "auto", seed: int = 0) -> IndexSpec:
    """Exact below ``ANN_THRESHOLD`` descriptors, two-stage from ``TWO_STAGE_FROM``, else
    HNSW (auto); or the kind asked.

    IVF uses nlist ~ 2 sqrt(n) rounded to a power of 2.
    """
    if kind not in KINDS:
        raise ValueError(f"unknown index kind {kind!r}; valid kinds: {', '.join(KINDS)}")
    if kind == TWO_STAGE or (kind == "auto" and n >= TWO_STAGE_FROM):
        from app.maps.global_index import GLOBAL_DIMS

        return IndexSpec(TWO_STAGE, dims=GLOBAL_DIMS, seed=seed)
    if kind == "flat" or (kind == "auto" and n < ANN_THRESHOLD):
        return IndexSpec("flat", seed=seed)
    if kind in ("auto", "hnsw"):
        return IndexSpec("hnsw", m=HNSW_M, ef_search=HNSW_EF_SEARCH, seed=seed)
    nlist = 2 ** max(4, round(math.log2(max(2.0 * math.sqrt(max(n, 1)), 16))))
    return IndexSpec("ivf", nlist=int(nlist), nprobe=DEFAULT_NPROBE, seed=seed)


def build_index(
    descriptors: np.ndarray,
    ids: np.ndarray,
    spec: IndexSpec,
    seed: int = 0,
    progress: Callable[[int, int], None] | None = None,
) -> faiss.Index:
    """An index over (N, D) float32 descriptors with int64 ``ids``.

    ``progress(done, total)`` reports descriptors added (HNSW: linked into the graph, while
    it is built; the others at the end).
    """
    x = np.ascontiguousarray(descriptors, np.float32)
    d = x.shape[1]
    index: Any
    if spec.kind == "flat":
        index = faiss.IndexIDMap(faiss.IndexFlatL2(d))
    elif spec.kind == "hnsw":
        index = faiss.IndexHNSWFlat(d, spec.m)
        index.hnsw.efConstruction = HNSW_EF_CONSTRUCTION
        index.hnsw.efSearch = spec.ef_search
    else:
        quantizer: Any = faiss.IndexFlatL2(d)
        ivf: Any = faiss.IndexIVFFlat(quantizer, d, spec.nlist, faiss.METRIC_L2)
        ivf.own_fields = True
        quantizer.this.disown()
        rng = np.random.default_rng(seed)
        n_train = min(len(x), 40 * spec.nlist)
        sample = x[np.sort(rng.choice(len(x), n_train, replace=False))]
        ivf.cp.seed = seed
        ivf.cp.niter = 10
        ivf.train(sample)
        ivf.nprobe = spec.nprobe
        index = ivf
    if len(x) and progress is not None and isinstance(index, faiss.IndexHNSW):
        _add_reporting(index, x, progress)
    elif len(x):
        _add(index, x, ids)
    if progress is not None:
        progress(len(x), len(x))
    return index


def _add_reporting(index: Any, x: np.ndarray, progress: Callable[[int, int], None]) -> None:
    """``index.add(x)`` on an empty HNSW index, reporting the nodes linked so far.

    FAISS adds all nodes in one call (adding in parts gives a worse graph: recall@2 0.96
    instead of 0.98 at efSearch 8 on the paper map, the parts being photos in order), and
    releases the GIL meanwhile: the add runs on a thread while this one counts the nodes whose
    first level-0 link is set, once the graph's tables are allocated (they are not resized
    after that, so reading them is safe; a count read mid-write is merely off by a few).
    """
    n = len(x)
    failed: list[BaseException] = []

    def run() -> None:
        try:
            index.add(x)
        except BaseException as exc:  # noqa: BLE001 - re-raised on the calling thread
            failed.append(exc)

    thread = threading.Thread(target=run, name="hnsw-add", daemon=True)
    thread.start()
    hnsw = index.hnsw
    while thread.is_alive():
        thread.join(PROGRESS_POLL_S)
        offsets, neighbors = hnsw.offsets, hnsw.neighbors
        if not thread.is_alive() or offsets.size() != n + 1:
            continue
        starts = faiss.rev_swig_ptr(offsets.data(), n + 1)
        if neighbors.size() != int(starts[n]):
            continue  # the neighbour table is not allocated yet
        links = faiss.rev_swig_ptr(neighbors.data(), int(starts[n]))
        linked = int(np.count_nonzero(links[starts[:n].astype(np.int64)] != -1))
        progress(min(linked, n - 1), n)
    if failed:
        raise failed[0]


def _add(index: Any, x: np.ndarray, ids: np.ndarray) -> None:
    if isinstance(index, faiss.IndexHNSW):  # ids are implicit: ntotal, ntotal + 1, ...
        if not np.array_equal(ids, np.arange(index.ntotal, index.ntotal + len(x))):
            raise ValueError("HNSW indexes take consecutive ids starting at ntotal")
        index.add(x)
    else:
        index.add_with_ids(x, np.ascontiguousarray(ids, np.int64))


def extend_index(index: Any, descriptors: np.ndarray, ids: np.ndarray) -> faiss.Index:
    """A copy of ``index`` with more vectors (the original is never mutated: it may be shared)."""
    out = faiss.clone_index(index)
    if isinstance(out, faiss.IndexIVF):
        out.nprobe = faiss.extract_index_ivf(index).nprobe
    if isinstance(out, faiss.IndexHNSW):
        out.hnsw.efSearch = index.hnsw.efSearch
    if len(descriptors):
        _add(out, np.ascontiguousarray(descriptors, np.float32), np.asarray(ids, np.int64))
    return out


def search(
    index: faiss.Index,
    queries: np.ndarray,
    k: int,
    exclude: np.ndarray | None = None,
    ef_search: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(dist (Q, k) float32 squared L2, ids (Q, k) int64; -1 past the end), skipping ``exclude``.

    ef_search: an HNSW index's candidate list for this search only (default the index's own;
    the index object is shared between threads, so it is never changed).
    """
    q = np.ascontiguousarray(queries, np.float32)
    ix: Any = index
    hnsw = isinstance(index, faiss.IndexHNSW)
    if (exclude is None or len(exclude) == 0) and not (hnsw and ef_search):
        dist, ids = index.search(q, k)
        return dist, ids
    kw: dict[str, Any] = {}
    if exclude is not None and len(exclude):
        batch = faiss.IDSelectorBatch(np.ascontiguousarray(exclude, np.int64))
        kw["sel"] = faiss.IDSelectorNot(batch)
    params: Any
    if isinstance(index, faiss.IndexIVF):
        params = faiss.SearchParametersIVF(nprobe=ix.nprobe, **kw)  # type: ignore[call-arg]
    elif hnsw:
        hnsw_params: Any = getattr(faiss, "SearchParametersHNSW")  # noqa: B009 (not in stubs)
        params = hnsw_params(efSearch=int(ef_search or ix.hnsw.efSearch), **kw)
    else:
        params = faiss.SearchParameters(**kw)
    dist, ids = index.search(q, k, params=params)
    return dist, ids


def merge_knn(
    a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray], k: int
) -> tuple[np.ndarray, np.ndarray]:
    """k smallest of two (dist, ids) result sets per query row; -1 ids sort last."""
    dist = np.concatenate([a[0], b[0]], axis=1)
    ids = np.concatenate([a[1], b[1]], axis=1)
    dist = np.where(ids < 0, np.inf, dist)
    order = np.argsort(dist, axis=1, kind="stable")[:, :k]
    d = np.take_along_axis(dist, order, axis=1).astype(np.float32)
    i = np.take_along_axis(ids, order, axis=1)
    d[i < 0] = np.finfo(np.float32).max
    return d, i


def write_index(index: faiss.Index, path: Path) -> None:
    faiss.write_index(index, str(path))


def read_index(path: Path, spec: IndexSpec | None = None) -> faiss.Index:
    try:
        index = faiss.read_index(str(path))
    except RuntimeError as exc:
        raise MapError(f"{path}: FAISS index unreadable ({exc}); rebuild the map") from exc
    if spec is not None and spec.nprobe and isinstance(index, faiss.IndexIVF):
        index.nprobe = spec.nprobe
    if spec is not None and spec.ef_search and isinstance(index, faiss.IndexHNSW):
        index.hnsw.efSearch = spec.ef_search
    return index


def recall_at_k(approx_ids: np.ndarray, exact_ids: np.ndarray) -> float:
    """Fraction of exact k-NN ids that the approximate search also returned (per row, averaged)."""
    if exact_ids.size == 0:
        return 1.0
    hits = 0
    for a, e in zip(approx_ids, exact_ids, strict=True):
        hits += len(np.intersect1d(a[a >= 0], e[e >= 0]))
    return hits / max(int((exact_ids >= 0).sum()), 1)
