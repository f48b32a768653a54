"""Importers: read photos with poses (and SfM points when known) into a ``MapSource``.

Formats: ``csv`` (folder + poses.csv), ``paper-mat`` (the seed paper's .mat database),
``colmap`` (text model), ``bundler`` (bundle.out + list.txt). ``load_source`` detects the
format when none is given.
"""

from __future__ import annotations

import importlib
from pathlib import Path

from app.errors import InvalidSource
from app.maps.model import MapSource

FORMATS = {
    "csv": "app.maps.importers.csv_folder",
    "paper-mat": "app.maps.importers.paper_mat",
    "colmap": "app.maps.importers.colmap",
    "bundler": "app.maps.importers.bundler",
}


def detect_format(path: Path) -> str:
    """The format of a source folder; InvalidSource when none matches."""
    from app.maps.importers.bundler import bundle_file
    from app.maps.importers.colmap import model_dir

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


def load_source(path: Path | str, format: str | None = None) -> MapSource:
    """Read a source folder in ``format`` (one of FORMATS) or the detected one."""
    path = Path(path)
    fmt = format or detect_format(path)
    if fmt not in FORMATS:
        raise ValueError(f"unknown source format {fmt!r}; valid formats: {', '.join(FORMATS)}")
    module = importlib.import_module(FORMATS[fmt])
    source: MapSource = module.load(path)
    source.meta.setdefault("source", str(path.resolve()))
    source.meta.setdefault("source_format", fmt)
    return source
