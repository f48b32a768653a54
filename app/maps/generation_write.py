"""Writing a new base generation (build, rebuild, compaction) and the 3D points' descriptors."""

from __future__ import annotations

import os
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from app.describe.extract import ImageFeatures
from app.describe.global_desc import HOG_DIM, train_vocabulary, vlad_many
from app.maps import index as fx
from app.maps.generation import (
    GEN_ARRAYS,
    INDEX_FILE,
    TWO_STAGE,
    VERSION,
    describe_files,
    fsync_dir,
    save_array,
    stored_arrays,
)
from app.progress import ProgressFn

POINT_RADIUS_PX = 3.0  # an observation takes the descriptor of a keypoint this close


def point_descriptors(
    n_points: int,
    dim: int,
    feats: Mapping[int, ImageFeatures],
    obs_point: np.ndarray,
    obs_image: np.ndarray,
    obs_xy: np.ndarray,
    radius: float = POINT_RADIUS_PX,
) -> np.ndarray:
    """(P, D) float32 mean SURF descriptor of the keypoints nearest each point's observations.

    For every observation (point p seen in image i at pixel xy) the nearest keypoint of image
    i within ``radius`` pixels contributes its descriptor to p's mean (the salient-point
    descriptors of the ICP-BP comparison in Yasin et al.). Points with no such keypoint: NaN.
    """
    sums = np.zeros((n_points, dim), np.float64)
    counts = np.zeros(n_points, np.int64)
    for image_id in np.unique(obs_image):
        f = feats.get(int(image_id))
        if f is None or len(f.xy) == 0:
            continue
        sel = obs_image == image_id
        dist, nearest = cKDTree(f.xy).query(obs_xy[sel], k=1, distance_upper_bound=radius)
        ok = np.isfinite(dist)
        pts = obs_point[sel][ok]
        np.add.at(sums, pts, f.descriptors[nearest[ok]])
        np.add.at(counts, pts, 1)
    out = np.full((n_points, dim), np.nan, np.float32)
    seen = counts > 0
    out[seen] = (sums[seen] / counts[seen, None]).astype(np.float32)
    return out


def write_generation(
    map_dir: Path,
    name: str,
    entries: Sequence[tuple[int, ImageFeatures]],
    dim: int,
    spec: fx.IndexSpec,
    point_desc: np.ndarray,
    points: tuple[np.ndarray, ...],
    reuse: tuple[Any, int] | None = None,
    progress: ProgressFn | None = None,
) -> dict[str, dict[str, Any]]:
    """Write ``map_dir/name/`` for ``entries`` (image id, features); returns its file table.

    ``reuse`` = (index, n) extends an existing index whose first n ids are entries' first n
    descriptors (compaction after additions only) instead of building it from scratch.
    ``progress(done, total)`` reports the descriptors indexed.
    """
    out = Path(map_dir) / name
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    if spec.kind == TWO_STAGE:
        return _write_two_stage(Path(map_dir), name, entries, dim, spec, point_desc, points,
                                progress)  # fmt: skip
    counts = np.array([len(f.xy) for _, f in entries], np.int64)
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)

    def cat(field: str, shape: tuple[int, ...], dtype: Any) -> np.ndarray:
        parts = [np.asarray(getattr(f, field), dtype).reshape(-1, *shape) for _, f in entries]
        return np.concatenate(parts) if parts else np.zeros((0, *shape), dtype)

    desc = cat("descriptors", (dim,), np.float32)
    arrays = {
        "image_ids": np.array([i for i, _ in entries], np.int64),
        "offsets": offsets,
        "histograms": cat("histogram", (256,), np.float32),
        "descriptors": desc,
        "kp_xy": cat("xy", (2,), np.float32),
        "kp_size": cat("size", (), np.float32),
        "kp_angle": cat("angle", (), np.float32),
        "kp_response": cat("response", (), np.float32),
        "kp_octave": cat("octave", (), np.int32),
        "desc_laplacian": cat("laplacian", (), np.int8),
        "point_descriptors": np.asarray(point_desc, np.float32).reshape(-1, dim),
        "points3d": np.asarray(points[0], np.float64).reshape(-1, 3),
        "obs_point": np.asarray(points[1], np.int64),
        "obs_image": np.asarray(points[2], np.int64),
        "obs_xy": np.asarray(points[3], np.float32).reshape(-1, 2),
    }
    assert set(arrays) == set(GEN_ARRAYS)
    arrays |= global_arrays(entries, desc, spec.seed)
    # this version's layout: the descriptors once, in faiss.index when it keeps them as they
    # are (the pose arrays are written beside, by app.maps.pose_build)
    stored = [k for k in stored_arrays(VERSION, spec.kind) if k in arrays]
    for key in stored:
        save_array(out / f"{key}.npy", arrays[key])
    ids = np.arange(len(desc), dtype=np.int64)
    if reuse is not None and reuse[1] <= len(desc):
        index = fx.extend_index(reuse[0], desc[reuse[1] :], ids[reuse[1] :])
    else:
        index = fx.build_index(desc, ids, spec, seed=spec.seed, progress=progress)
    fx.write_index(index, out / INDEX_FILE)
    with open(out / INDEX_FILE, "rb+") as f:
        os.fsync(f.fileno())
    fsync_dir(out)
    rels = [f"{name}/{k}.npy" for k in stored] + [f"{name}/{INDEX_FILE}"]
    return describe_files(Path(map_dir), rels)


def _write_two_stage(
    map_dir: Path,
    name: str,
    entries: Sequence[tuple[int, ImageFeatures]],
    dim: int,
    spec: fx.IndexSpec,
    point_desc: np.ndarray,
    points: tuple[np.ndarray, ...],
    progress: ProgressFn | None,
) -> dict[str, dict[str, Any]]:
    """``write_generation`` of a two-stage map: the photos' arrays streamed to disk
    (``app.maps.feature_store``), never all in memory."""
    from app.maps.feature_store import write_two_stage

    out = map_dir / name
    got, index = write_two_stage(out, entries, dim, spec, progress, len(entries))
    small = {
        **got,
        "point_descriptors": np.asarray(point_desc, np.float32).reshape(-1, dim),
        "points3d": np.asarray(points[0], np.float64).reshape(-1, 3),
        "obs_point": np.asarray(points[1], np.int64),
        "obs_image": np.asarray(points[2], np.int64),
        "obs_xy": np.asarray(points[3], np.float32).reshape(-1, 2),
    }
    for key, a in small.items():
        save_array(out / f"{key}.npy", a)
    fx.write_index(index, out / INDEX_FILE)
    with open(out / INDEX_FILE, "rb+") as f:
        os.fsync(f.fileno())
    fsync_dir(out)
    stored = [k for k in stored_arrays(VERSION, spec.kind) if not k.startswith("pose_")]
    rels = [f"{name}/{k}.npy" for k in stored] + [f"{name}/{INDEX_FILE}"]
    return describe_files(map_dir, rels)


def global_arrays(
    entries: Sequence[tuple[int, ImageFeatures]], descriptors: np.ndarray, seed: int = 0
) -> dict[str, np.ndarray]:
    """The whole-image descriptors of a generation (``app.describe.global_desc``): each image's
    HOG (a zero row where its stored features predate HOG), a VLAD vocabulary learnt from all
    ``descriptors`` (N, D) and each image's VLAD over it."""
    hog = np.zeros((len(entries), HOG_DIM), np.float32)
    for n, (_, f) in enumerate(entries):
        if f.hog is not None and np.asarray(f.hog).shape == (HOG_DIM,):
            hog[n] = f.hog
    words = train_vocabulary(descriptors, seed=seed)
    return {
        "global_hog": hog,
        "vlad_words": words,
        "global_vlad": vlad_many([f.descriptors for _, f in entries], words),
    }
