"""Feature extraction for map photos: SURF keypoints + descriptors and grey-level histograms.

Runs in a process pool across cores (SURF is per-photo independent), with an optional tqdm
bar and a ``progress(done, total)`` callback (the HTTP job status). The histogram is the
256-bin grey-level histogram normalised to sum 1 that the EMD backend compares (Yasin et al.,
after Rubner et al. 1998).
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import os
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from app.errors import InvalidImage, InvalidSource
from app.progress import ProgressFn

# Map defaults, chosen for the service: ~1000 strongest keypoints keep a 478-photo map near
# 0.5 M descriptors (fast to load and to search) while leaving hundreds per photo for matching.
DEFAULT_HESSIAN = 400.0
DEFAULT_MAX_KEYPOINTS = 1000

# The per-keypoint arrays of ``app.features.Features``, in its field order; ImageFeatures
# carries them under the same names (plus the photo's histogram and size).
KEYPOINT_FIELDS = ("xy", "size", "angle", "response", "octave", "laplacian", "descriptors")


@dataclass(frozen=True)
class ExtractConfig:
    """How a map's photos are described; stored in the manifest so queries can match it."""

    hessian_threshold: float = DEFAULT_HESSIAN
    max_keypoints: int = DEFAULT_MAX_KEYPOINTS
    extended: bool = False  # 128-D descriptors instead of 64-D

    def surf_config(self) -> Any:
        """The ``app.features.SurfConfig`` with these values."""
        from app.features import SurfConfig

        return SurfConfig(
            hessian_threshold=self.hessian_threshold,
            max_keypoints=self.max_keypoints,
            extended=self.extended,
        )

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @staticmethod
    def from_json(d: dict[str, Any]) -> ExtractConfig:
        names = {f.name for f in dataclasses.fields(ExtractConfig)}
        return ExtractConfig(**{k: v for k, v in d.items() if k in names})


@dataclass(frozen=True)
class ImageFeatures:
    """SURF output of one photo plus its histogram.

    xy (N, 2) float32 OpenCV pixel coordinates; size, angle, response (N,) float32;
    octave (N,) int32; laplacian (N,) int8 (+1/-1); descriptors (N, D) float32 unit L2;
    histogram (256,) float32 summing to 1; width, height in pixels. Strongest first.
    """

    xy: np.ndarray
    size: np.ndarray
    angle: np.ndarray
    response: np.ndarray
    octave: np.ndarray
    laplacian: np.ndarray
    descriptors: np.ndarray
    histogram: np.ndarray
    width: int
    height: int

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays by name (what a feature file stores)."""
        return {f: getattr(self, f) for f in (*KEYPOINT_FIELDS, "histogram")}


def grey_histogram(gray: np.ndarray) -> np.ndarray:
    """(256,) float32 histogram of a (H, W) uint8 image, normalised to sum 1."""
    counts = np.bincount(gray.reshape(-1), minlength=256).astype(np.float64)
    return (counts / max(counts.sum(), 1.0)).astype(np.float32)


def read_gray(path: Path) -> np.ndarray:
    """(H, W) uint8 grey image of a file; InvalidSource naming the file when unreadable."""
    from app.features import to_gray

    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InvalidSource(f"image {Path(path).name!r} ({path}) cannot be read as an image")
    return np.ascontiguousarray(to_gray(image))


def describe_gray(gray: np.ndarray, config: ExtractConfig) -> ImageFeatures:
    """SURF (``app.features.detect_and_describe``) on one grey image, capped at max_keypoints."""
    from app.features import detect_and_describe

    if gray.ndim != 2 or gray.dtype != np.uint8 or gray.size == 0:
        raise InvalidImage(
            f"expected a non-empty (H, W) uint8 image, got {gray.shape} {gray.dtype}"
        )
    f = detect_and_describe(gray, config.surf_config())  # capped at max_keypoints
    n = len(f.xy)
    return ImageFeatures(
        xy=np.ascontiguousarray(f.xy, np.float32).reshape(n, 2),
        size=np.ascontiguousarray(f.size, np.float32),
        angle=np.ascontiguousarray(f.angle, np.float32),
        response=np.ascontiguousarray(f.response, np.float32),
        octave=np.ascontiguousarray(f.octave, np.int32),
        laplacian=np.ascontiguousarray(f.laplacian, np.int8),
        descriptors=np.ascontiguousarray(f.descriptors, np.float32),
        histogram=grey_histogram(gray),
        width=int(gray.shape[1]),
        height=int(gray.shape[0]),
    )


def describe_file(path: Path, config: ExtractConfig) -> ImageFeatures:
    return describe_gray(read_gray(path), config)


def _init_worker() -> None:
    """One SURF thread per worker process: the pool already has one process per core, and
    numba's parallel kernels in every worker would run cores x workers threads on the cores
    (measured on the paper scene, 2 cores, 2 workers: 1 thread per worker extracts about
    twice as fast as 2 threads per worker, which spin against each other)."""
    from app.features._jit import set_threads

    set_threads(1)


def _worker(args: tuple[int, str, ExtractConfig]) -> tuple[int, ImageFeatures]:
    i, path, config = args
    return i, describe_file(Path(path), config)


def _pool_context() -> Any:
    # Not fork: a parent that already ran OpenMP code (FAISS, numba) cannot fork safely, and
    # the server runs threads. forkserver workers start clean and are forked from a server
    # that has imported the SURF code once.
    if "forkserver" in mp.get_all_start_methods():
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(["app.maps.extract", "app.features"])
        return ctx
    return mp.get_context("spawn")


def extract_all(
    paths: Sequence[Path],
    config: ExtractConfig,
    workers: int | None = None,
    progress: ProgressFn | None = None,
    bar: bool = False,
) -> list[ImageFeatures]:
    """Features of every path, in order; ``workers`` defaults to the number of cores."""
    total = len(paths)
    workers = max(1, min(workers or os.cpu_count() or 1, total or 1))
    out: list[ImageFeatures | None] = [None] * total
    tq = None
    if bar:
        from tqdm import tqdm

        tq = tqdm(total=total, desc="extract", unit="img")

    def done(n: int) -> None:
        if tq is not None:
            tq.update(1)
        if progress is not None:
            progress(n, total)

    try:
        jobs = [(i, str(p), config) for i, p in enumerate(paths)]
        if workers == 1:
            for n, job in enumerate(jobs, 1):
                i, feats = _worker(job)
                out[i] = feats
                done(n)
        else:
            ctx = _pool_context()
            with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker) as pool:
                for n, (i, feats) in enumerate(pool.map(_worker, jobs, chunksize=1), 1):
                    out[i] = feats
                    done(n)
    finally:
        if tq is not None:
            tq.close()
    return [f for f in out if f is not None]
