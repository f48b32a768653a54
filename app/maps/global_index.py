"""The first stage of a large map: one compact whole-image code per reference, searched.

Every reference's whole-image descriptors (``app.describe.global_desc``: VLAD of its local
descriptors, HOG of its thumbnail) are joined into one vector (each cue unit L2, the two
weighed alike: ``joined``), projected by PCA learnt from the map's own references onto its
``GLOBAL_DIMS`` strongest axes (Jegou & Chum 2012: PCA-whitening of VLAD, here with the
variances flattened by a square root only), and unit-normalised: a (d,) code whose inner
product ranks the references like the full descriptors do, in a fraction of the bytes.

Up to ``FLAT_MAX`` references the codes are searched exhaustively, stored as float16
(``IndexScalarQuantizer`` fp16: 2 bytes a dimension); past it, an inverted file of product
codes (``IndexIVFPQ``, Jegou et al. 2011: ``PQ_BYTES`` bytes a reference) finds ``REFINE`` x k
candidates, which the float16 codes on disk (``global_codes.npy``, memory-mapped) score
exactly. The PCA is computed here in float64 (numpy) rather than by FAISS's PCAMatrix, whose
LAPACK calls may differ from run to run with several threads: the same map and seed give the
same bytes (tests/maps/test_reproducible.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import faiss
import numpy as np

GLOBAL_DIMS = 256
FLAT_MAX = 50_000  # references searched exhaustively (fp16 codes: 512 bytes each)
PQ_BYTES = 32  # bytes of a product code (8 dimensions per sub-quantizer)
NPROBE = 32
REFINE = 8  # product-code candidates per wanted result, rescored with the exact codes
PCA_SAMPLE = 3_000  # references the PCA is learnt from (evenly spread; one thread: below)
TRAIN_SAMPLE = 65_536  # references the inverted file and product codes are trained on


def joined(vlad: np.ndarray | None, hog: np.ndarray | None) -> np.ndarray:
    """(M, V + H) float32: the rows of the cues given side by side, each cue scaled so that
    it weighs alike (unit rows / sqrt(number of cues)); zero-width cues are left out."""
    parts = [np.asarray(c, np.float32) for c in (vlad, hog) if c is not None and c.shape[-1]]
    if not parts:
        raise ValueError("a global code needs VLAD or HOG")
    rows = [p.reshape(len(parts[0]) if p.ndim == 2 else 1, -1) for p in parts]
    scale = np.float32(1.0 / np.sqrt(len(rows)))
    return np.concatenate(rows, axis=1) * scale


@dataclass(frozen=True)
class Projection:
    """mean (G,) float32, axes (G, d) float32 (PCA axes scaled by the inverse square root of
    the square root of their variance): ``encode`` maps joined vectors to unit codes."""

    mean: np.ndarray
    axes: np.ndarray

    def encode(self, x: np.ndarray) -> np.ndarray:
        """(M, d) float32 unit rows of (M, G) joined vectors."""
        y = (np.asarray(x, np.float32) - self.mean) @ self.axes
        y /= np.linalg.norm(y, axis=1, keepdims=True) + 1e-12
        return np.ascontiguousarray(y, np.float32)


def train_projection(x: np.ndarray, dims: int = GLOBAL_DIMS) -> Projection:
    """The PCA of (M, G) joined vectors (at most ``PCA_SAMPLE`` of them, evenly spread), onto
    min(dims, M - 1, G) axes, each axis's sign fixed (its largest component positive). On one
    BLAS thread: LAPACK's eigensolvers may round differently with another thread count."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        return _pca(np.asarray(x, np.float32), dims)


def _pca(x: np.ndarray, dims: int) -> Projection:
    m, g = x.shape
    pick = np.linspace(0, m - 1, min(m, PCA_SAMPLE)).astype(np.int64)
    sample = x[pick].astype(np.float64)
    mean = sample.mean(axis=0)
    centred = sample - mean
    d = max(1, min(dims, len(pick) - 1, g))
    # the smaller of the two Gram matrices: M' x M' when fewer samples than dimensions
    if len(pick) < g:
        val, vec = np.linalg.eigh(centred @ centred.T)
        order = np.argsort(-val, kind="stable")[:d]
        axes = centred.T @ vec[:, order]
        axes /= np.linalg.norm(axes, axis=0, keepdims=True) + 1e-12
        val = val[order]
    else:
        val, vec = np.linalg.eigh(centred.T @ centred)
        order = np.argsort(-val, kind="stable")[:d]
        axes, val = vec[:, order], val[order]
    sign = np.sign(axes[np.argmax(np.abs(axes), axis=0), np.arange(axes.shape[1])])
    axes = axes * np.where(sign == 0, 1.0, sign)
    var = np.maximum(val / max(len(pick) - 1, 1), 1e-12)
    axes = axes / var**0.25
    return Projection(mean.astype(np.float32), axes.astype(np.float32))


def build_code_index(codes: np.ndarray, seed: int = 0) -> faiss.Index:
    """The index over (M, d) float32 unit codes (module docstring), row i = reference i."""
    m, d = codes.shape
    x = np.ascontiguousarray(codes, np.float32)
    if m <= FLAT_MAX:
        index: Any = faiss.IndexScalarQuantizer(
            d, faiss.ScalarQuantizer.QT_fp16, faiss.METRIC_INNER_PRODUCT
        )
        index.add(x)
        return index
    nlist = int(2 ** round(np.log2(2.0 * np.sqrt(m))))
    quantizer: Any = faiss.IndexFlatIP(d)
    ivf: Any = faiss.IndexIVFPQ(quantizer, d, nlist, PQ_BYTES, 8, faiss.METRIC_INNER_PRODUCT)
    ivf.own_fields = True
    quantizer.this.disown()
    ivf.cp.seed = seed
    ivf.pq.cp.seed = seed
    pick = np.linspace(0, m - 1, min(m, TRAIN_SAMPLE)).astype(np.int64)
    ivf.train(x[pick])
    ivf.nprobe = NPROBE
    ivf.add(x)
    return ivf


def search_codes(
    index: Any, codes: np.ndarray, queries: np.ndarray, k: int, removed: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(scores (Q, k) float32 inner products, rows (Q, k) int64; -1 past the end) of the k
    best references of each (Q, d) query code, skipping the rows ``removed``. ``codes``: the
    (M, d) float16 codes (memory-mapped), rescoring an inverted file's candidates exactly."""
    q = np.ascontiguousarray(queries, np.float32)
    m = int(index.ntotal)
    want = min(k + len(removed), m)
    if want <= 0:
        return np.zeros((len(q), k), np.float32), np.full((len(q), k), -1, np.int64)
    if isinstance(index, faiss.IndexIVF):
        _, cand = index.search(q, min(m, REFINE * want))
        scores = np.full(cand.shape, -np.inf, np.float32)
        for i, row in enumerate(cand):
            ok = row >= 0
            scores[i, ok] = np.asarray(codes[row[ok]], np.float32) @ q[i]
    else:
        scores, cand = index.search(q, want)
    if len(removed):
        scores = np.where(np.isin(cand, removed), -np.inf, scores)
    order = np.argsort(-scores, axis=1, kind="stable")[:, :k]
    s = np.take_along_axis(scores, order, axis=1)
    r = np.where(np.isfinite(s), np.take_along_axis(cand, order, axis=1), -1)
    out_s = np.full((len(q), k), -np.inf, np.float32)
    out_r = np.full((len(q), k), -1, np.int64)
    out_s[:, : s.shape[1]], out_r[:, : r.shape[1]] = s, r
    return out_s, out_r
