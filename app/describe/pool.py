"""Features of many map photos at once: a process pool across cores (each photo is
independent), with an optional tqdm bar and a ``progress(done, total)`` callback (the HTTP
job status)."""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from app.describe.config import ExtractConfig
from app.describe.extract import ImageFeatures, describe_file, single_threaded
from app.describe.spool import FeatureSpool, finished, stored_or_list
from app.progress import ProgressFn


def _worker(args: tuple[int, str, ExtractConfig]) -> tuple[int, ImageFeatures]:
    i, path, config = args
    return i, describe_file(Path(path), config)


def _pool_context() -> Any:
    # Not fork: a parent that already ran OpenMP code (FAISS, numba) cannot fork safely, and
    # the server runs threads. forkserver workers start clean and are forked from a server
    # that has imported the SURF code once.
    if "forkserver" in mp.get_all_start_methods():
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(["app.describe.pool", "app.features"])
        return ctx
    return mp.get_context("spawn")


def extract_all(
    paths: Sequence[Path],
    config: ExtractConfig,
    workers: int | None = None,
    progress: ProgressFn | None = None,
    bar: bool = False,
    ray_address: str | None = None,
    spool: FeatureSpool | None = None,
) -> Sequence[ImageFeatures]:
    """Features of every path, in order; ``workers`` defaults to the number of cores. With
    ``ray_address``, described on that Ray cluster instead (``app.describe.ray_pool``: the
    same features). With ``spool`` (as long as ``paths``), each photo's features go to it as
    they arrive and the spool is returned: a list otherwise."""
    if ray_address:
        from app.describe.ray_pool import extract_on_ray

        return extract_on_ray(paths, config, ray_address, progress, bar, spool)
    total = len(paths)
    workers = max(1, min(workers or os.cpu_count() or 1, total or 1))
    out = stored_or_list(spool, total)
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
            with ProcessPoolExecutor(workers, mp_context=ctx, initializer=single_threaded) as pool:
                for n, (i, feats) in enumerate(pool.map(_worker, jobs, chunksize=1), 1):
                    out[i] = feats
                    done(n)
    finally:
        if tq is not None:
            tq.close()
    return finished(out)
