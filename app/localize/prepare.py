"""Making a map ready to localize against: build or rebuild it, then calibrate it.

Storage (``app.maps``) stores; the localizer's own calibration (Table 6's average selection,
``app.localize.calibration``) runs here, after every build and rebuild, whoever asks for it:
the command line, the admin API and the embedded default map.
"""

from __future__ import annotations

import fcntl
import logging
import os
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from app.describe.config import ExtractConfig
from app.errors import MapError
from app.localize.calibration import calibrate_map
from app.maps.build import build_map
from app.maps.calibration_meta import MapCalibration
from app.maps.default import INDEX_DIR, RECIPE, is_current, read_recipe, recipe_digest
from app.maps.generation import read_manifest
from app.maps.importers import load_source
from app.maps.model import MapSource
from app.maps.snapshot import Map
from app.maps.writer import MapWriter
from app.progress import Plan, ProgressFn, Reporter, WatchFn, both, duration
from app.scene import render_scene


def prepare_map(
    source: MapSource, out: Path | str, report: Reporter | None = None, **build_options: Any
) -> Map:
    """``app.maps.build.build_map(source, out, **build_options)``, then calibrated (with a
    line from ``report`` when it starts and when it is done)."""
    build_map(source, out, **build_options)
    writer = MapWriter(out)
    report = report or Reporter()
    t0 = time.monotonic()
    report.note(
        "calibrate: the average of the top 1..4 on the map's own photos (Table 6)", "calibrate"
    )
    calibrate_map(writer)
    report.note(f"calibrate: done in {duration(time.monotonic() - t0)}")
    return writer.snapshot


# The stages of a rebuild and the share of its time each takes, roughly (the default map's
# rebuild: extraction about a quarter of the whole, the calibration about half): a job's
# progress over the whole rebuild, not over its extraction alone.
REBUILD_STAGES = {"extract": 1.0, "index": 1.0, "calibrate": 2.0}


def rebuild_map(
    writer: MapWriter, report: Callable[[float, str], None] | None = None, **rebuild_options: Any
) -> Map:
    """``writer.rebuild(**rebuild_options)``, then calibrated again on the new features.

    ``report(fraction, stage)``, when given, follows the whole rebuild: the stage at work
    (``REBUILD_STAGES``, then "done") and the fraction of the rebuild done, 1 at the end.
    """
    plan = Plan(REBUILD_STAGES, report) if report is not None else None
    if plan is not None:
        rebuild_options["progress"] = both(rebuild_options.get("progress"), plan.stage("extract"))
        rebuild_options["index_progress"] = plan.stage("index")
    writer.rebuild(**rebuild_options)
    calibrate_map(writer, progress=plan.stage("calibrate") if plan is not None else None)
    if plan is not None:
        plan.done()
    return writer.snapshot


def is_calibrated(map_dir: Path) -> bool:
    """True when the map's manifest holds the current version of the per-backend calibration
    (``app.localize.calibration``); a map built before it answers without its refusal bounds."""
    return MapCalibration.of(read_manifest(map_dir).get("meta", {})).current


def ensure_default_map(
    index_dir: Path | None = None,
    progress: ProgressFn | None = None,
    bar: bool = False,
    log: logging.Logger | None = None,
    watch: WatchFn | None = None,
) -> Path:
    """Path of the default map, building it first when missing or built from another recipe.

    The recipe renders the synthetic ``paper`` scene (no download) and builds its map; a
    current map calibrated by an older version is calibrated again (no re-extraction). Two
    processes racing to build it are serialised by an ``flock`` on ``index/.default.lock``;
    the second finds the finished map and reuses it. ``progress(done, total)`` reports photos
    extracted. Every stage (render, extract, index, triangulate, calibrate) reports its counts
    and the time left: as tqdm bars with ``bar``, as lines in ``log`` (every 10 % or 5 s)
    otherwise; ``watch`` receives every report (``app.progress.WatchFn``).
    """
    index_dir = Path(index_dir) if index_dir is not None else INDEX_DIR
    recipe = read_recipe(index_dir)
    digest = recipe_digest(recipe)
    out = index_dir / recipe.get("name", "default")
    current = is_current(out, digest)
    if current and is_calibrated(out):
        return out
    if not os.access(index_dir, os.W_OK):
        if current:  # calibrated by an older version: served without its refusal bounds
            return out
        raise MapError(
            f"{out}: the default map is missing or built from another recipe, and "
            f"{index_dir} cannot be written; build it with `python -m app map default` where "
            "it can be, or serve another map (VPR_MAP)"
        )
    report = Reporter(bar=bar, log=log, label="default map: ", watch=watch)
    with open(index_dir / ".default.lock", "a+") as lock:
        fcntl.flock(lock.fileno(), fcntl.LOCK_EX)
        if is_current(out, digest):  # built by another process while we waited
            if not is_calibrated(out):  # built before per-backend calibration: add it
                calibrate_map(MapWriter(out))
            return out
        t0 = time.monotonic()
        report.note(
            f"building {out} from {index_dir / RECIPE} (once): render, extract, index, "
            "triangulate, calibrate"
        )
        scene_dir = index_dir / f".{out.name}-scene"
        shutil.rmtree(scene_dir, ignore_errors=True)
        scene = recipe.get("scene", {})
        try:
            render = report.stage("render", "photo")
            render_scene(scene_dir, scene.get("preset", "paper"), int(scene.get("seed", 0)),
                         on_progress=render and render.start(),
                         gray=bool(scene.get("gray", False)))  # fmt: skip
            source = load_source(scene_dir, recipe.get("format"))
            source.meta.update({"recipe_digest": digest, "recipe": recipe})
            extract = report.stage("extract", "photo")
            prepare_map(
                source,
                out,
                report=report,
                config=ExtractConfig.from_json(recipe.get("extract", {})),
                progress=both(progress, extract and extract.start()),
                index_progress=report.stage("index", "descriptor"),
                pose_progress=report.stage("triangulate", "pair"),
                index_kind=recipe.get("index", "auto"),
                overwrite=True,
                name=recipe.get("name", "default"),
            )
        finally:
            shutil.rmtree(scene_dir, ignore_errors=True)  # the map keeps its photos (links)
        report.note(f"built in {duration(time.monotonic() - t0)}")
    return out
