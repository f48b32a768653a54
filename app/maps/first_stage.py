"""A loaded two-stage map's first stage: its references' compact codes, searched, and the
whole-image descriptors of any few references read from storage.

What stays in memory per reference is the code index (``app.maps.global_index``: 512 bytes in
fp16 up to 50k references, ``PQ_BYTES`` + 8 past that) and the row tables below; the full
VLAD and HOG rows, the float16 codes and every local feature stay in the generation's
memory-mapped arrays, read for the shortlist only (``app.maps.feature_store``). Images added
since the base get their codes from the base's vocabulary and projection, searched exactly
beside it; removed ones are skipped.
"""

from __future__ import annotations

from functools import cached_property
from typing import Any

import numpy as np

from app.describe.global_desc import vlad
from app.maps.global_index import Projection, joined, search_codes


class Rows:
    """Rows of a whole-image descriptor by map row, read on demand: base rows from the
    generation's (memory-mapped) array, added images' from memory. ``self[rows]`` is an
    (len(rows), W) float32 array; ``shape`` is (M, W)."""

    def __init__(
        self, base: np.ndarray, base_row: np.ndarray, delta: dict[int, np.ndarray]
    ) -> None:
        self._base, self._base_row, self._delta = base, base_row, delta
        self.shape = (len(base_row), int(base.shape[1]))

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, rows: Any) -> np.ndarray:
        idx = np.arange(self.shape[0])[rows]
        out = np.zeros((len(idx), self.shape[1]), np.float32)
        b = self._base_row[idx]
        inb = b >= 0
        if inb.any():
            order = np.argsort(b[inb], kind="stable")  # ascending reads of the file
            got = np.asarray(self._base[b[inb][order]], np.float32)
            out[np.flatnonzero(inb)[order]] = got
        for j in np.flatnonzero(~inb):
            v = self._delta.get(int(idx[j]))
            if v is not None and v.shape == (self.shape[1],):
                out[j] = v
        return out


class FirstStage:
    """The first stage of a two-stage map (module docstring).

    index: the code index over the base generation's references (its rows: storage order);
    codes: (Mb, d) float16 memory-mapped; row_of_base: (Mb,) map row of each base reference
    (-1: removed); delta_codes (A, d) float32 and delta_rows (A,) of the images added since.
    """

    def __init__(
        self,
        index: Any,
        projection: Projection,
        codes: np.ndarray,
        words: np.ndarray,
        row_of_base: np.ndarray,
        delta_codes: np.ndarray,
        delta_rows: np.ndarray,
    ) -> None:
        self.index, self.projection, self.codes, self.words = index, projection, codes, words
        self.row_of_base = row_of_base
        self.delta_codes, self.delta_rows = delta_codes, delta_rows
        self._removed = np.flatnonzero(row_of_base < 0).astype(np.int64)

    def encode(
        self, descriptors: np.ndarray, hog: np.ndarray | None, vlad_of: np.ndarray | None = None
    ) -> np.ndarray:
        """(1, d) code of one photo's local descriptors (strongest first) and HOG (None: a
        zero HOG, for callers that have descriptors alone); ``vlad_of``: their VLAD over the
        map's words when the caller has it already."""
        v = vlad(descriptors, self.words) if vlad_of is None else vlad_of
        g = joined(v[None], None if hog is None else np.asarray(hog, np.float32)[None])
        if hog is None:  # the HOG half left empty: the VLAD half weighs as in the map's codes
            g = np.concatenate([g / np.sqrt(2.0), np.zeros((1, self._hog_width()))], axis=1)
        return self.projection.encode(g)

    def _hog_width(self) -> int:
        return int(self.projection.mean.shape[0] - self.words.size)

    def search(self, code: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(scores (k,), map rows (k,) int64) of the k best references for a (1, d) code,
        best first; rows -1 past the end."""
        s, r = search_codes(self.index, self.codes, code, k, self._removed)
        s, r = s[0], r[0]
        rows = np.where(r >= 0, self.row_of_base[np.maximum(r, 0)], -1)
        if len(self.delta_rows):
            s = np.concatenate([s, (self.delta_codes @ code[0]).astype(np.float32)])
            rows = np.concatenate([rows, self.delta_rows])
        s = np.where(rows >= 0, s, -np.inf)
        order = np.argsort(-s, kind="stable")[:k]
        return s[order], np.where(np.isfinite(s[order]), rows[order], -1)

    def scores(self, code: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """(n,) float64 likeness of a (1, d) code to each of the given map rows (their exact
        codes: the base's read from storage, 2 bytes a value; an added image's from memory);
        -inf for a row that has no code."""
        base_of, added = self._code_of_row
        rows = np.asarray(rows, np.int64)
        rows = np.where((rows >= 0) & (rows < len(base_of) - 1), rows, len(base_of) - 1)
        out = np.full(len(rows), -np.inf)
        b, a = base_of[rows], added[rows]
        if (b >= 0).any():
            sel = np.flatnonzero(b >= 0)
            order = np.argsort(b[sel])  # read the memory-mapped codes in storage order
            got = np.asarray(self.codes[b[sel][order]], np.float32) @ code[0].astype(np.float32)
            out[sel[order]] = got
        if (a >= 0).any():
            sel = np.flatnonzero(a >= 0)
            out[sel] = self.delta_codes[a[sel]] @ code[0]
        return out

    @cached_property
    def _code_of_row(self) -> tuple[np.ndarray, np.ndarray]:
        """((R + 1,) base code of each map row, (R + 1,) added code of each map row; -1:
        none, and the last entry -1 for any row beyond), made once: ``scores`` looks rows up
        on every query with a prior."""
        n = int(max(self.row_of_base.max(initial=-1), self.delta_rows.max(initial=-1))) + 2
        base_of = np.full(n, -1, np.int64)
        valid = np.flatnonzero(self.row_of_base >= 0)
        base_of[self.row_of_base[valid]] = valid
        added = np.full(n, -1, np.int64)
        added[self.delta_rows] = np.arange(len(self.delta_rows))
        return base_of, added

    def memory_bytes(self) -> tuple[int, int]:
        """(bytes this first stage keeps in memory whatever the map's size: the projection
        and the vocabulary; bytes that grow with the references: the code index, its row
        tables and the added images' codes)."""
        import faiss

        index = int(faiss.serialize_index(self.index).nbytes)
        rows = (self.row_of_base, self.delta_codes, self.delta_rows)
        fixed = self.projection.mean.nbytes + self.projection.axes.nbytes + self.words.nbytes
        return int(fixed), index + sum(int(a.nbytes) for a in rows)
