"""What a loaded two-stage map adds to its snapshot (``app.maps.snapshot.Map``): its
whole-image descriptors read by row from storage and its first stage (``load``), the bare
k-NN search of a photo's descriptors over the first stage's references (``knn``), and what
it keeps in memory and reads per query (``info``, for ``map info``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from app.describe.extract import ImageFeatures
from app.describe.global_desc import vlad
from app.maps import db
from app.maps import first_stage as fs
from app.maps.global_index import Projection, joined

# References the first stage hands a bare k-NN search (``Map.search`` on a two-stage map,
# for callers that have descriptors alone: the paper's SURF voting, the calibration).
SEARCH_SHORTLIST = 32


def load(
    arrays: dict[str, np.ndarray],
    index: Any,
    order: list[db.ImageRow],
    base_row: dict[int, int],
    delta: dict[int, ImageFeatures],
    words: np.ndarray,
    known: dict[int, np.ndarray],
    delta_vlad: dict[int, np.ndarray],
) -> tuple[fs.Rows, fs.Rows, fs.FirstStage]:
    """(VLAD rows, HOG rows, the first stage) of a two-stage generation's ``arrays`` and
    code ``index`` for the snapshot's rows ``order``; an added image's VLAD is taken from
    ``known`` (its parent snapshot's) or computed, and kept in ``delta_vlad``."""
    base_row_of = np.full(len(order), -1, np.int64)
    row_of_base = np.full(len(arrays["image_ids"]), -1, np.int64)
    vl, hog, rows = {}, {}, []
    for n, r in enumerate(order):
        f = delta.get(r.id)
        if f is None:
            base_row_of[n] = base_row[r.id]
            row_of_base[base_row_of[n]] = n
            continue
        if r.id not in known:
            known = {**known, r.id: vlad(f.descriptors, words)}
        vl[n] = delta_vlad.setdefault(r.id, known[r.id])
        if f.hog is not None:
            hog[n] = np.asarray(f.hog, np.float32)
        rows.append(n)
    global_vlad = fs.Rows(arrays["global_vlad"], base_row_of, vl)
    global_hog = fs.Rows(arrays["global_hog"], base_row_of, hog)
    proj = Projection(np.asarray(arrays["global_mean"]), np.asarray(arrays["global_axes"]))
    d = int(proj.axes.shape[1])
    added = np.zeros((len(rows), d), np.float32)
    if rows:
        hogs = np.stack([hog.get(n, np.zeros(global_hog.shape[1], np.float32))
                         for n in rows])  # fmt: skip
        added = proj.encode(joined(np.stack([vl[n] for n in rows]), hogs))
    stage = fs.FirstStage(
        index, proj, arrays["global_codes"], words, row_of_base, added, np.array(rows, np.int64)
    )
    return global_vlad, global_hog, stage


def knn(
    stage: fs.FirstStage,
    image_ids: np.ndarray,
    descriptor_block: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    q: np.ndarray,
    k: int,
) -> tuple[np.ndarray, np.ndarray]:
    """A two-stage map's k-NN of descriptors ``q`` of one photo: the references the first
    stage finds for their VLAD alone (``SEARCH_SHORTLIST``), their descriptors
    (``descriptor_block``) searched exactly."""
    import faiss

    _, rows = stage.search(stage.encode(q, None), SEARCH_SHORTLIST)
    xb, gids = descriptor_block(image_ids[rows[rows >= 0]])
    dist = np.full((len(q), k), np.finfo(np.float32).max, np.float32)
    out = np.full((len(q), k), -1, np.int64)
    kk = min(k, len(gids))
    if kk and len(q):
        d, i = faiss.knn(q, xb, kk)
        dist[:, :kk], out[:, :kk] = d, np.where(i >= 0, gids[np.maximum(i, 0)], -1)
    return dist, out


def info(stage: fs.FirstStage, n_images: int, n_descriptors: int, dim: int) -> dict[str, Any]:
    """What a two-stage map keeps in memory and reads per query (``map info``)."""
    n = max(n_images, 1)
    fixed, grows = stage.memory_bytes()
    per_desc = dim * 2 + 25  # float16 descriptor + keypoint fields on disk
    return {
        "codes": int(stage.projection.axes.shape[1]),
        "code_index": type(stage.index).__name__,
        "memory_bytes_fixed": fixed,
        "memory_bytes_per_reference": round(grows / n, 1),
        "local_bytes_per_reference_on_disk": round(n_descriptors * per_desc / n, 1),
    }
