"""What the pose needs to know about a map, computed once per snapshot: the camera its
references share, the reference spacing, and the covariance inflation calibrated on its own
photos (``app.localize.pose.calibration``)."""

from __future__ import annotations

import threading
import weakref
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from app.localize.pose.camera import shared_camera
from app.localize.pose.covariance import DEFAULT_INFLATION
from app.maps.calibration_meta import MapCalibration
from app.maps.model import ReferenceMap


@dataclass(frozen=True)
class MapGeometry:
    """shared: (intrinsics (4,), (width, height)) of every reference, or None; max_spacing:
    the largest nearest-neighbour distance between reference centres (map units);
    inflation: (position, orientation) inflation of the pose covariance per inlier
    (``app.localize.pose.covariance.inflate``)."""

    shared: tuple[np.ndarray, tuple[int, int]] | None
    max_spacing: float
    inflation: tuple[float, float] = DEFAULT_INFLATION


_GEOMETRY: weakref.WeakKeyDictionary[object, MapGeometry] = weakref.WeakKeyDictionary()
_GEOMETRY_LOCK = threading.Lock()


def map_geometry(ref_map: ReferenceMap) -> MapGeometry:
    """The map's ``MapGeometry``, computed once per snapshot."""
    with _GEOMETRY_LOCK:
        geo = _GEOMETRY.get(ref_map)
    if geo is None:
        centres = np.asarray(ref_map.positions, np.float64).reshape(-1, 3)
        spacing = 0.0
        if len(centres) >= 2:
            d, _ = cKDTree(centres).query(centres, k=2)
            spacing = float(d[:, 1].max())
        inflation = MapCalibration.of(getattr(ref_map, "meta", None)).pose_inflation
        geo = MapGeometry(shared_camera(ref_map), spacing, inflation or DEFAULT_INFLATION)
        with _GEOMETRY_LOCK:
            _GEOMETRY[ref_map] = geo
    return geo
