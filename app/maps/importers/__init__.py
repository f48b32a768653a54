"""Importers: read photos with poses (and SfM points when known) into a ``MapSource``.

Formats: ``csv`` (folder + poses.csv), ``paper-mat`` (the seed paper's .mat database),
``colmap`` (text model), ``bundler`` (bundle.out + list.txt), ``rosbag`` (a robot's ROS 1 or
ROS 2 recording), ``exif-gps`` (photos whose EXIF carries GPS). ``load_source`` detects the
format when none is given (a bag is told by its ``.bag`` suffix or ``metadata.yaml``).
"""

from __future__ import annotations

import importlib
import inspect
from pathlib import Path
from typing import Any

from app.errors import InvalidSource
from app.geo import GeoOrigin
from app.maps.model import MapSource

FORMATS = {
    "csv": "app.maps.importers.csv_folder",
    "paper-mat": "app.maps.importers.paper_mat",
    "colmap": "app.maps.importers.colmap",
    "bundler": "app.maps.importers.bundler",
    "rosbag": "app.maps.importers.rosbag",
    "exif-gps": "app.maps.importers.exif_gps",
}


def detect_format(path: Path) -> str:
    """The format of a source folder; InvalidSource when none matches."""
    from app.maps.importers.bundler import bundle_file
    from app.maps.importers.colmap import model_dir

    if path.is_file() and path.suffix == ".bag" or (path / "metadata.yaml").is_file():
        return "rosbag"
    if not path.is_dir():
        raise InvalidSource(f"{path}: source folder not found")
    if model_dir(path) is not None:
        return "colmap"
    if bundle_file(path) is not None:
        return "bundler"
    if (path / "cameras.mat").is_file() and (path / "observations.mat").is_file():
        return "paper-mat"
    if (path / "poses.csv").is_file():
        return "csv"
    raise InvalidSource(
        f"{path}: cannot tell the format (no poses.csv, cameras.mat + observations.mat, "
        "COLMAP cameras/images/points3D.txt or bundle.out); pass --format"
    )


def load_source(
    path: Path | str, format: str | None = None, origin: GeoOrigin | None = None, **options: Any
) -> MapSource:
    """Read a source in ``format`` (one of FORMATS) or the detected one, with that format's
    ``options`` (a bag's topics...); ``origin``: the geodetic origin of the source's ENU
    frame, which the map then carries (an importer that converts GPS uses it as its origin).
    ValueError for an option the format does not take."""
    path = Path(path)
    fmt = format or detect_format(path)
    if fmt not in FORMATS:
        raise ValueError(f"unknown source format {fmt!r}; valid formats: {', '.join(FORMATS)}")
    module = importlib.import_module(FORMATS[fmt])
    takes = inspect.signature(module.load).parameters
    wrong = sorted(k for k in options if k not in takes)
    if wrong:
        raise ValueError(f"format {fmt!r} does not take {', '.join(wrong)}")
    if origin is not None and "origin" in takes:
        options["origin"] = origin
    source: MapSource = module.load(path, **options)
    if origin is not None:
        source.meta.setdefault("geo_origin", origin.to_meta())
    source.meta.setdefault("source", str(path.resolve()))
    source.meta.setdefault("source_format", fmt)
    return source
