"""A two-stage generation's local features on disk, written in one pass over the photos.

A map of 10^5 photos has ~10^8 local descriptors: they never sit in memory together, at build
or at serve time. ``write_two_stage`` streams each photo's features into the generation's
.npy files (``NpyAppender``: a header of fixed size, rewritten with the final shape once the
rows are in), then derives the whole-image descriptors and the first stage's codes from what
it wrote, reading it back memory-mapped. Served, the same files are memory-mapped
(``app.maps.generation.load_arrays``): a query reads its shortlist's rows (~150 bytes a
descriptor) through the page cache; nothing else of them is resident.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from app.describe.extract import ImageFeatures
from app.describe.global_desc import HOG_DIM, train_vocabulary, vlad
from app.maps import global_index as gx
from app.progress import ProgressFn

HEADER_BYTES = 128  # magic, version, length, the header dict padded with spaces (NPY 1.0)
VOCABULARY_SAMPLE = 65_536  # descriptors the VLAD words are learnt from, evenly spread
CHUNK = 4096  # references encoded at a time


class NpyAppender:
    """An .npy file of rows of one dtype and row shape, appended to, its header written with
    the final row count on ``close`` (the header's size does not change, so the rows stay
    where they are)."""

    def __init__(self, path: Path, dtype: Any, row: tuple[int, ...]) -> None:
        self.path, self.dtype, self.row = Path(path), np.dtype(dtype), tuple(row)
        self.rows = 0
        self._f = open(self.path, "wb")
        self._f.write(self._header(0))

    def _header(self, rows: int) -> bytes:
        d = {"descr": self.dtype.str, "fortran_order": False, "shape": (rows, *self.row)}
        text = repr(d).encode("latin1")
        pad = HEADER_BYTES - 10 - len(text) - 1
        if pad < 0:
            raise ValueError(f"{self.path}: header of shape {d['shape']} too long")
        return (
            b"\x93NUMPY\x01\x00"
            + (HEADER_BYTES - 10).to_bytes(2, "little")
            + text
            + (b" " * pad + b"\n")
        )

    def append(self, rows: np.ndarray) -> None:
        a = np.ascontiguousarray(rows, self.dtype).reshape(-1, *self.row)
        self._f.write(a.tobytes())
        self.rows += len(a)

    def close(self) -> None:
        self._f.seek(0)
        self._f.write(self._header(self.rows))
        self._f.flush()
        import os

        os.fsync(self._f.fileno())
        self._f.close()


def npy_shape(path: Path) -> tuple[int, ...]:
    """The shape in an .npy file's header."""
    with open(path, "rb") as f:
        head = f.read(HEADER_BYTES * 2)
    n = int.from_bytes(head[8:10], "little")
    return tuple(ast.literal_eval(head[10 : 10 + n].decode("latin1"))["shape"])


KEYPOINT_ARRAYS = {  # name: (ImageFeatures field, dtype, row shape)
    "kp_xy": ("xy", np.float32, (2,)),
    "kp_size": ("size", np.float32, ()),
    "kp_angle": ("angle", np.float32, ()),
    "kp_response": ("response", np.float32, ()),
    "kp_octave": ("octave", np.int32, ()),
    "desc_laplacian": ("laplacian", np.int8, ()),
}


def write_two_stage(
    out: Path,
    entries: Iterable[tuple[int, ImageFeatures]],
    dim: int,
    spec: Any,
    progress: ProgressFn | None = None,
    total: int = 0,
) -> tuple[dict[str, np.ndarray], Any]:
    """Write the per-photo arrays of a two-stage generation into ``out`` in one pass over
    ``entries`` (image id, features), then its whole-image descriptors and codes; returns
    (the small arrays the caller writes itself: image_ids, offsets, the vocabulary and the
    projection; the code index). ``progress(done, total)`` reports photos written."""
    files = {
        name: NpyAppender(out / f"{name}.npy", dtype, row)
        for name, (_, dtype, row) in KEYPOINT_ARRAYS.items()
    }
    files["descriptors"] = NpyAppender(out / "descriptors.npy", np.float16, (dim,))
    files["histograms"] = NpyAppender(out / "histograms.npy", np.float32, (256,))
    files["global_hog"] = NpyAppender(out / "global_hog.npy", np.float32, (HOG_DIM,))
    ids, counts = [], []
    for n, (image_id, f) in enumerate(entries, 1):
        for name, (field, _, _) in KEYPOINT_ARRAYS.items():
            files[name].append(np.asarray(getattr(f, field)))
        files["descriptors"].append(np.asarray(f.descriptors, np.float32).astype(np.float16))
        files["histograms"].append(np.asarray(f.histogram, np.float32))
        hog = np.zeros(HOG_DIM, np.float32)
        if f.hog is not None and np.asarray(f.hog).shape == (HOG_DIM,):
            hog = np.asarray(f.hog, np.float32)
        files["global_hog"].append(hog)
        ids.append(int(image_id))
        counts.append(len(f.xy))
        if progress is not None:
            progress(n, max(total, n))
    for a in files.values():
        a.close()
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    desc = np.load(out / "descriptors.npy", mmap_mode="r")
    pick = np.linspace(0, max(len(desc) - 1, 0), min(len(desc), VOCABULARY_SAMPLE))
    words = train_vocabulary(np.asarray(desc[pick.astype(np.int64)], np.float32), seed=spec.seed)
    vl = NpyAppender(out / "global_vlad.npy", np.float32, (len(words) * dim,))
    for r in range(len(ids)):
        vl.append(vlad(np.asarray(desc[offsets[r] : offsets[r + 1]], np.float32), words)[None])
    vl.close()
    vlads = np.load(out / "global_vlad.npy", mmap_mode="r")
    hogs = np.load(out / "global_hog.npy", mmap_mode="r")
    sample = np.linspace(0, len(ids) - 1, min(len(ids), gx.PCA_SAMPLE)).astype(np.int64)
    proj = gx.train_projection(gx.joined(vlads[sample], hogs[sample]), spec.dims or gx.GLOBAL_DIMS)
    codes = NpyAppender(out / "global_codes.npy", np.float16, (proj.axes.shape[1],))
    for s in range(0, len(ids), CHUNK):
        codes.append(proj.encode(gx.joined(vlads[s : s + CHUNK], hogs[s : s + CHUNK])))
    codes.close()
    stored = np.asarray(np.load(out / "global_codes.npy", mmap_mode="r"), np.float32)
    small = {
        "image_ids": np.array(ids, np.int64),
        "offsets": offsets,
        "vlad_words": words,
        "global_mean": proj.mean,
        "global_axes": proj.axes,
    }
    return small, gx.build_code_index(stored, spec.seed)
