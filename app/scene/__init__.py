"""The synthetic "two rounds around a church" scene: a generator of map sources.

``render_scene(out, preset)`` writes photos, poses, intrinsics, 3D points and observations in
the layouts the map importers read (``app.maps.importers``); nothing here imports the maps.
"""

from app.scene.config import PRESETS, SceneConfig, get_preset, scene_cameras
from app.scene.driver import render_scene

__all__ = ["PRESETS", "SceneConfig", "get_preset", "render_scene", "scene_cameras"]
