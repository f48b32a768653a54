"""The vectors a FAISS index stores, as a numpy view of its own memory (no copy)."""

from __future__ import annotations

from typing import Any

import faiss
import numpy as np


class _Owned:
    """A numpy view of memory that an index owns, keeping the index alive as long as any
    array made from it (``np.asarray(_Owned(...))`` has it as its base)."""

    def __init__(self, view: np.ndarray, owner: Any) -> None:
        interface = dict(view.__array_interface__)
        interface["data"] = (interface["data"][0], True)  # read-only
        self.__array_interface__ = interface
        self._view, self._owner = view, owner


def stored_vectors(index: Any) -> np.ndarray | None:
    """(N, D) float32 read-only view of the vectors an index stores, in id order, or None.

    The exact index (``IndexIDMap(IndexFlatL2)`` with ids 0..N-1) and HNSW (ids are rows)
    keep every vector unchanged; the view shares the index's memory (no copy) and keeps the
    index alive. IVF lists keep them grouped by list, other indexes encoded: None.
    """
    if isinstance(index, faiss.IndexHNSW):
        flat = faiss.downcast_index(index.storage)
    elif isinstance(index, faiss.IndexIDMap):
        ids = faiss.vector_to_array(index.id_map)
        if not np.array_equal(ids, np.arange(index.ntotal)):
            return None
        flat = faiss.downcast_index(index.index)
    else:
        flat = index
    if not isinstance(flat, faiss.IndexFlat) or flat.ntotal != index.ntotal:
        return None
    n, d = int(flat.ntotal), int(flat.d)
    if n == 0:
        return np.zeros((0, d), np.float32)
    view = faiss.rev_swig_ptr(flat.get_xb(), n * d).reshape(n, d)
    return np.asarray(_Owned(view, index))
