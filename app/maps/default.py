"""The embedded default map: built once from ``index/default.json`` into ``index/default/``.

The recipe renders the synthetic ``paper`` scene (no download) and builds its map. Two
processes racing to build it are serialised by an ``flock`` on ``index/.default.lock``; the
second finds the finished map and reuses it. A map built from an older recipe is rebuilt.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import shutil
from pathlib import Path
from typing import Any

from app.errors import MapError
from app.maps.extract import ExtractConfig, ProgressFn

INDEX_DIR = Path(__file__).resolve().parents[2] / "index"
RECIPE = "default.json"


def read_recipe(index_dir: Path) -> dict[str, Any]:
    path = index_dir / RECIPE
    try:
        recipe: dict[str, Any] = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise MapError(f"{path}: default-map recipe unreadable ({exc})") from exc
    return recipe


def recipe_digest(recipe: dict[str, Any]) -> str:
    text = json.dumps(recipe, sort_keys=True).encode()
    return hashlib.blake2b(text, digest_size=8).hexdigest()


def _is_current(map_dir: Path, digest: str) -> bool:
    from app.maps.generation import read_manifest

    try:
        manifest = read_manifest(map_dir)
    except MapError:
        return False
    return manifest.get("meta", {}).get("recipe_digest") == digest


def ensure_default_map(
    index_dir: Path | None = None, progress: ProgressFn | None = None, bar: bool = False
) -> Path:
    """Path of the default map, building it first when missing or built from another recipe.

    ``progress(done, total)`` reports photos extracted (rendering comes first, unreported).
    """
    from app.maps.build import build_map
    from app.maps.importers import load_source
    from app.maps.scene import render_scene

    index_dir = Path(index_dir) if index_dir is not None else INDEX_DIR
    recipe = read_recipe(index_dir)
    digest = recipe_digest(recipe)
    out = index_dir / recipe.get("name", "default")
    if _is_current(out, digest):
        return out
    with open(index_dir / ".default.lock", "a+") as lock:
        fcntl.flock(lock.fileno(), fcntl.LOCK_EX)
        if _is_current(out, digest):  # built by another process while we waited
            return out
        scene_dir = index_dir / f".{out.name}-scene"
        shutil.rmtree(scene_dir, ignore_errors=True)
        scene = recipe.get("scene", {})
        render_scene(scene_dir, scene.get("preset", "paper"), int(scene.get("seed", 0)), bar)
        try:
            source = load_source(scene_dir, recipe.get("format"))
            source.meta.update({"recipe_digest": digest, "recipe": recipe})
            build_map(
                source,
                out,
                ExtractConfig.from_json(recipe.get("extract", {})),
                progress=progress,
                bar=bar,
                index_kind=recipe.get("index", "auto"),
                overwrite=True,
                name=recipe.get("name", "default"),
            )
        finally:
            shutil.rmtree(scene_dir, ignore_errors=True)  # the map keeps its photos (links)
    return out
