"""Making a map ready to localize against: build or rebuild it, then calibrate it.

Storage (``app.maps``) stores; the localizer's own calibration (Table 6's average selection,
``app.localize.calibration``) runs here, after every build and rebuild, whoever asks for it:
the command line, the admin API and the embedded default map.
"""

from __future__ import annotations

import fcntl
import os
import shutil
from pathlib import Path
from typing import Any

from app.errors import MapError
from app.localize.calibration import calibrate_map
from app.maps.build import build_map
from app.maps.default import INDEX_DIR, is_current, read_recipe, recipe_digest
from app.maps.extract import ExtractConfig, ProgressFn
from app.maps.importers import load_source
from app.maps.model import MapSource
from app.maps.snapshot import Map
from app.maps.writer import MapWriter
from app.scene import render_scene


def prepare_map(source: MapSource, out: Path | str, **build_options: Any) -> Map:
    """``app.maps.build.build_map(source, out, **build_options)``, then calibrated."""
    build_map(source, out, **build_options)
    writer = MapWriter(out)
    calibrate_map(writer)
    return writer.snapshot


def rebuild_map(writer: MapWriter, **rebuild_options: Any) -> Map:
    """``writer.rebuild(**rebuild_options)``, then calibrated again on the new features."""
    writer.rebuild(**rebuild_options)
    calibrate_map(writer)
    return writer.snapshot


def ensure_default_map(
    index_dir: Path | None = None, progress: ProgressFn | None = None, bar: bool = False
) -> Path:
    """Path of the default map, building it first when missing or built from another recipe.

    The recipe renders the synthetic ``paper`` scene (no download) and builds its map. Two
    processes racing to build it are serialised by an ``flock`` on ``index/.default.lock``;
    the second finds the finished map and reuses it. ``progress(done, total)`` reports photos
    extracted (rendering comes first, unreported).
    """
    index_dir = Path(index_dir) if index_dir is not None else INDEX_DIR
    recipe = read_recipe(index_dir)
    digest = recipe_digest(recipe)
    out = index_dir / recipe.get("name", "default")
    if is_current(out, digest):
        return out
    if not os.access(index_dir, os.W_OK):
        raise MapError(
            f"{out}: the default map is missing or built from another recipe, and "
            f"{index_dir} cannot be written; build it with `python -m app map default` where "
            "it can be, or serve another map (VPR_MAP)"
        )
    with open(index_dir / ".default.lock", "a+") as lock:
        fcntl.flock(lock.fileno(), fcntl.LOCK_EX)
        if is_current(out, digest):  # built by another process while we waited
            return out
        scene_dir = index_dir / f".{out.name}-scene"
        shutil.rmtree(scene_dir, ignore_errors=True)
        scene = recipe.get("scene", {})
        render_scene(scene_dir, scene.get("preset", "paper"), int(scene.get("seed", 0)), bar)
        try:
            source = load_source(scene_dir, recipe.get("format"))
            source.meta.update({"recipe_digest": digest, "recipe": recipe})
            prepare_map(
                source,
                out,
                config=ExtractConfig.from_json(recipe.get("extract", {})),
                progress=progress,
                bar=bar,
                index_kind=recipe.get("index", "auto"),
                overwrite=True,
                name=recipe.get("name", "default"),
            )
        finally:
            shutil.rmtree(scene_dir, ignore_errors=True)  # the map keeps its photos (links)
    return out
