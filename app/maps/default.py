"""Where the embedded default map lives: its recipe ``index/default.json`` and its folder.

The recipe names the synthetic scene to render and the settings of its map; a map whose
manifest records another recipe's digest, or that was written in an older format (without
the pose points), is out of date. Building it is
``app.localize.prepare.ensure_default_map``.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from app.errors import MapError
from app.maps.generation import VERSION, read_manifest

INDEX_DIR = Path(__file__).resolve().parents[2] / "index"
RECIPE = "default.json"


def read_recipe(index_dir: Path) -> dict[str, Any]:
    path = index_dir / RECIPE
    try:
        recipe: dict[str, Any] = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise MapError(f"{path}: default-map recipe unreadable ({exc})") from exc
    return recipe


def default_map_dir(index_dir: Path | None = None) -> Path:
    """Where the default map is (or will be) built: ``index/<recipe name>``."""
    index_dir = Path(index_dir) if index_dir is not None else INDEX_DIR
    return index_dir / str(read_recipe(index_dir).get("name", "default"))


def recipe_digest(recipe: dict[str, Any]) -> str:
    text = json.dumps(recipe, sort_keys=True).encode()
    return hashlib.blake2b(text, digest_size=8).hexdigest()


def is_current(map_dir: Path, digest: str) -> bool:
    """True when ``map_dir`` holds a map of this format built from the recipe with this digest."""
    try:
        manifest = read_manifest(map_dir)
    except MapError:
        return False
    if manifest.get("version") != VERSION:
        return False
    return manifest.get("meta", {}).get("recipe_digest") == digest
