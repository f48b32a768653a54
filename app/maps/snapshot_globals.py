"""A snapshot's whole-image descriptors (``app.maps.snapshot.Map``,
``app.describe.global_desc``): ``load`` gives them by row, in memory on a small map, read by
row from storage with the first stage on a two-stage one; ``knn`` is a two-stage map's bare
k-NN search of a photo's descriptors over the first stage's references; ``info`` what such
a map keeps in memory and reads per query (``map info``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.describe.extract import ImageFeatures
from app.describe.global_desc import vlad
from app.maps import db
from app.maps import first_stage as fs
from app.maps.exact_knn import block_knn
from app.maps.global_index import Projection, joined

# References the first stage hands a bare k-NN search (``Map.search`` on a two-stage map,
# for callers that have descriptors alone: the paper's SURF voting, the calibration).
SEARCH_SHORTLIST = 32


@dataclass(frozen=True)
class Globals:
    """``hog`` (M, H) and ``vlad`` (M, V) float32 unit rows (arrays, or ``first_stage.Rows``
    read from storage), ``words`` (K, D); each None when the map lacks it (generations
    before version 4; HOG also when a photo's stored features predate it: then no photo's
    HOG is used); ``first_stage`` on a two-stage map."""

    hog: np.ndarray | fs.Rows | None
    vlad: np.ndarray | fs.Rows | None
    words: np.ndarray | None
    first_stage: fs.FirstStage | None


def load(
    arrays: dict[str, np.ndarray],
    index: Any,
    order: list[db.ImageRow],
    base_row: dict[int, int],
    delta: dict[int, ImageFeatures],
    known: dict[int, np.ndarray],
    delta_vlad: dict[int, np.ndarray],
    two_stage: bool,
) -> Globals:
    """The whole-image descriptors of the snapshot's rows ``order`` (``base_row``: a base
    image's row in the generation's ``arrays``; ``delta``: the added images' features); an
    added image's VLAD is taken from ``known`` (its parent snapshot's) or computed, and kept
    in ``delta_vlad``."""
    if "global_hog" not in arrays:
        return Globals(None, None, None, None)
    words = np.asarray(arrays["vlad_words"], np.float32)
    if two_stage:
        vl_rows, hog_rows, stage = _two_stage(
            arrays, index, order, base_row, delta, words, known, delta_vlad
        )  # fmt: skip
        return Globals(hog_rows, vl_rows, words, stage)
    hog = np.zeros((len(order), arrays["global_hog"].shape[1]), np.float32)
    vl = np.zeros((len(order), arrays["global_vlad"].shape[1]), np.float32)
    for n, r in enumerate(order):
        f = delta.get(r.id)
        if f is None:
            hog[n] = arrays["global_hog"][base_row[r.id]]
            vl[n] = arrays["global_vlad"][base_row[r.id]]
            continue
        if f.hog is not None and f.hog.shape == hog.shape[1:]:
            hog[n] = f.hog
        if len(words):
            vl[n] = _added_vlad(r.id, f, words, known, delta_vlad)
    has_hog = len(order) > 0 and bool(np.all(np.linalg.norm(hog, axis=1) > 0))
    if not len(words):
        return Globals(hog if has_hog else None, None, None, None)
    return Globals(hog if has_hog else None, vl, words, None)


def _added_vlad(
    image_id: int,
    features: ImageFeatures,
    words: np.ndarray,
    known: dict[int, np.ndarray],
    delta_vlad: dict[int, np.ndarray],
) -> np.ndarray:
    """An added image's VLAD: its parent snapshot's (``known``), else computed; kept in
    ``delta_vlad`` for the snapshots made from this one."""
    got = known.get(image_id)
    if got is None:
        got = vlad(features.descriptors, words)
    return delta_vlad.setdefault(image_id, got)


def _two_stage(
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
        vl[n] = _added_vlad(r.id, f, words, known, delta_vlad)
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
    _, rows = stage.search(stage.encode(q, None), SEARCH_SHORTLIST)
    xb, gids = descriptor_block(image_ids[rows[rows >= 0]])
    return block_knn(q, xb, gids, k, float(np.finfo(np.float32).max))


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
