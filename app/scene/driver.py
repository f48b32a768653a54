"""The render driver of the synthetic scene: every photo rendered in a process pool.

The output folder is readable by the map importers (images + ``poses.csv``, and the paper's
``.mat`` layout); see ``app.scene.write`` for the files and ``app.scene.config`` for presets.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from app.progress import ProgressFn
from app.scene import write as scene_write
from app.scene.config import SceneCamera, SceneConfig, SceneSummary, get_preset, scene_cameras
from app.scene.geometry import church_faces, intrinsics
from app.scene.render import World, build_world, develop, render_view, visible_points


@dataclass(frozen=True)
class _Job:
    """What every photo of one render shares (set once per worker process)."""

    world: World
    config: SceneConfig
    seed: int
    image_dir: str
    gray: bool = False


_JOB: _Job | None = None
_SCENE_FILES = {
    "images",
    "poses.csv",
    "cameras.json",
    "points3D.mat",
    "observations.mat",
    "cameras.mat",
    "scene.json",
    "contact_sheet.png",
}


def _init_worker(job: _Job | None, single_thread: bool = True) -> None:
    global _JOB
    if single_thread:  # the pool already uses every core
        cv2.setNumThreads(1)
    _JOB = job


def _render_one(cam: SceneCamera) -> tuple[int, np.ndarray, np.ndarray]:
    """Render, develop and write one photo; returns (sequence, point idx, point xy)."""
    job = _JOB
    assert job is not None, "_init_worker must run first"
    cfg = job.config
    K = intrinsics(cfg.width, cfg.height, cfg.fov_deg)
    img, fid = render_view(job.world, K, cam.R_cw, cam.position, cfg.width, cfg.height)
    rng = np.random.default_rng([job.seed, 3, cam.sequence])  # one stream per photo
    photo = develop(img, rng, cfg.exposure, cfg.noise, cfg.blur, cfg.gamma, cfg.white_balance)
    if job.gray:  # what SURF reads, a third of the bytes (BGR to grey as app.features does)
        photo = cv2.cvtColor(photo, cv2.COLOR_BGR2GRAY)
    path = os.path.join(job.image_dir, cam.name)
    if not cv2.imwrite(path, photo):
        raise OSError(f"could not write {path}; check the disk and the folder's permissions")
    idx, xy = visible_points(job.world, K, cam.R_cw, cam.position, fid)
    return cam.sequence, idx, xy


def _cpu_seconds() -> float:
    """User + system CPU time of this process and its finished children."""
    import resource

    total = 0.0
    for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN):
        r = resource.getrusage(who)
        total += r.ru_utime + r.ru_stime
    return total


def _prepare_out(out: Path) -> Path:
    """Create ``out/images``; refuse a folder holding anything but an earlier scene's files."""
    out.mkdir(parents=True, exist_ok=True)
    foreign = sorted(p.name for p in out.iterdir() if p.name not in _SCENE_FILES)
    if foreign:
        raise ValueError(
            f"{out} holds files that are not a scene's ({', '.join(foreign[:3])}"
            f"{', ...' if len(foreign) > 3 else ''}); choose an empty folder"
        )
    (out / "scene.json").unlink(missing_ok=True)  # written last: it marks a complete scene
    images = out / "images"
    images.mkdir(exist_ok=True)
    for stale in images.glob("*.png"):
        stale.unlink()
    return images


def render_scene(
    out: Path,
    preset: str = "paper",
    seed: int = 0,
    progress: bool = False,
    workers: int | None = None,
    on_progress: ProgressFn | None = None,
    gray: bool = False,
    photometric: dict[str, float] | None = None,
) -> SceneSummary:
    """Render a preset into ``out`` (images, poses, intrinsics, 3D points, observations).

    Photos are rendered in parallel by a process pool of ``workers`` (default: every core;
    1 renders in this process). The output is the same for the same preset and seed, whatever
    the number of workers. ``scene.json`` is written last, so its presence marks a complete
    scene; an earlier scene in ``out`` is replaced. ``progress`` draws a bar;
    ``on_progress(done, total)`` is called after each photo. ``gray`` writes 8-bit grey
    photos instead of BGR (the grey SURF reads from the BGR ones, at a third of the size).
    ``photometric`` overrides the preset's jitter (keys ``exposure``, ``gamma``,
    ``white_balance``; 0 turns one off).
    """
    config = get_preset(preset)
    if photometric:
        unknown = sorted(set(photometric) - set(config.photometric))
        if unknown:
            raise ValueError(f"unknown photometric jitter {unknown}; valid: {config.photometric}")
        values: dict[str, Any] = {k: float(v) for k, v in photometric.items()}
        config = replace(config, **values)
    if not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    t0 = time.perf_counter()
    cpu0 = _cpu_seconds()
    out = Path(out)
    image_dir = _prepare_out(out)
    world = build_world(church_faces(), seed, config.tex_res, config.point_density)
    cams = scene_cameras(config)
    t_world = time.perf_counter() - t0
    n_workers = max(1, min(workers or os.cpu_count() or 1, len(cams)))
    results: list[tuple[int, np.ndarray, np.ndarray]] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(cams), desc=f"scene {preset}", unit="photo")
    job = _Job(world, config, seed, str(image_dir), gray)

    def rendered(r: tuple[int, np.ndarray, np.ndarray]) -> None:
        results.append(r)
        if bar is not None:
            bar.update()
        if on_progress is not None:
            on_progress(len(results), len(cams))

    if n_workers == 1:
        _init_worker(job, single_thread=False)
        try:
            for r in map(_render_one, cams):
                rendered(r)
        finally:
            _init_worker(None, single_thread=False)
    else:
        ctx = mp.get_context("spawn")  # fork would inherit OpenCV's thread pool and hang
        with ctx.Pool(n_workers, initializer=_init_worker, initargs=(job,)) as pool:
            for r in pool.imap_unordered(_render_one, cams, chunksize=4):
                rendered(r)
    if bar is not None:
        bar.close()
    t_render = time.perf_counter() - t0 - t_world
    results.sort(key=lambda r: r[0])
    stats = scene_write.write_scene(out, config, seed, world, cams, results)
    seconds = time.perf_counter() - t0
    timing = {
        "world_s": round(t_world, 3),
        "render_s": round(t_render, 3),
        "total_s": round(seconds, 3),
        "cpu_s": round(_cpu_seconds() - cpu0, 3),  # this process and its workers
        "workers": n_workers,
    }
    scene_write.write_scene_json(out, config, seed, stats, timing)
    return SceneSummary(
        out,
        preset,
        seed,
        len(cams),
        stats["n_points"],
        stats["n_observations"],
        stats["n_truncated"],
        seconds,
        out / "contact_sheet.png",
    )
