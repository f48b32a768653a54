"""A localization prior: where the photo is already known to be, roughly (the robot's last
pose, a GNSS fix, a session's own belief). Only the references within ``radius`` of
``centre`` are candidates of place recognition (``app.localize.place.recognize``): the k-NN
search runs over their descriptors alone, exactly, and a look-alike place across town can
neither win nor make the answer ambiguous. No reference outside the radius is ever answered.

``Prior.horizontal`` measures the distance in x, y only (a GNSS fix without a trusted
height, on a map whose frame is ENU, z up).
"""

from __future__ import annotations

import threading
import weakref
from dataclasses import dataclass

import numpy as np

from app.geo import GeoOrigin
from app.maps.model import ReferenceMap


@dataclass(frozen=True)
class Prior:
    """The ball (or, ``horizontal``, the vertical cylinder) of radius ``radius`` map units
    about ``centre`` (3,) float64 where the photo was taken.

    ``compare``: the photo is compared with the references within the ball alone (the k-NN
    search over their descriptors, the cues z-scored among them: fast on a big map); False:
    compared with every reference as without a prior, and only the places within the ball
    are verified and may answer. A robot session's own prior is of the second kind: its
    track reads the frame's appearance over the whole map, and one compared with a few
    references alone looked to it like every other place had vanished (at night its
    localized share fell from 0.56 to 0.38, GardensPoint day_left -> night_right, SURF,
    frames 50-99).
    """

    centre: np.ndarray
    radius: float
    horizontal: bool = False
    compare: bool = True

    def __post_init__(self) -> None:
        c = np.asarray(self.centre, np.float64).reshape(-1)
        if c.shape != (3,) or not np.isfinite(c).all():
            raise ValueError(f"a prior's centre is 3 finite numbers x,y,z, got {c.tolist()}")
        if not (np.isfinite(self.radius) and self.radius > 0):
            raise ValueError(f"a prior's radius must be a finite number > 0, got {self.radius}")
        object.__setattr__(self, "centre", c)

    def contains(self, positions: np.ndarray) -> np.ndarray:
        """(R,) bool: which of (R, 3) positions lie within the radius."""
        d = np.asarray(positions, np.float64).reshape(-1, 3) - self.centre
        if self.horizontal:
            d = d[:, :2]
        return np.einsum("ij,ij->i", d, d) <= self.radius * self.radius

    def describe(self) -> str:
        c = ", ".join(f"{v:g}" for v in self.centre)
        return f"within {self.radius:g} of ({c})" + (" in x, y" if self.horizontal else "")


def parse_near(text: str) -> np.ndarray:
    """(3,) float64 of ``x,y,z``; ValueError saying what is wrong."""
    parts = str(text).split(",")
    try:
        values = np.array([float(p) for p in parts], np.float64)
    except ValueError:
        values = np.zeros(0)
    if values.shape != (3,) or not np.isfinite(values).all():
        raise ValueError(f"near must be three finite numbers x,y,z (map units), got {text!r}")
    return values


def prior_of(
    ref_map: ReferenceMap,
    near: str | None,
    radius: float | None,
    lat: float | None = None,
    lon: float | None = None,
) -> Prior | None:
    """The prior of ``POST /localize``'s ``near=x,y,z`` or ``lat, lon`` (on a map with a
    geodetic origin; the distance is then horizontal) with ``radius``; None without either.
    ValueError says what is missing or wrong."""
    geo = lat is not None or lon is not None
    if near is None and not geo:
        if radius is not None:
            raise ValueError("radius needs near=x,y,z or lat, lon")
        return None
    if near is not None and geo:
        raise ValueError("give near=x,y,z or lat, lon, not both")
    if radius is None:
        raise ValueError("a prior needs radius (map units; metres on a geo-referenced map)")
    if near is not None:
        return Prior(parse_near(near), float(radius))
    if lat is None or lon is None:
        raise ValueError("lat and lon go together")
    origin = GeoOrigin.of(ref_map.meta)
    if origin is None:
        raise ValueError(
            "this map has no geodetic origin: lat, lon cannot be placed on it; use near=x,y,z"
        )
    GeoOrigin(lat, lon, origin.alt)  # validates the ranges
    return Prior(origin.to_enu(lat, lon, origin.alt), float(radius), horizontal=True)


def session_prior(
    position: np.ndarray, confidence: float, radius: float, sure: float = 0.9
) -> Prior | None:
    """The prior a robot session's track gives its next frame: None unless the track is sure
    (``confidence`` >= ``sure``, the track's own ``localized`` level), else the ball of
    ``radius`` about its ``position`` (3,), verifying only (``compare`` False). ``radius``
    should cover how far the robot can move between two frames plus the place radius
    (``prior_radius``)."""
    if not confidence >= sure:
        return None
    return Prior(np.asarray(position, np.float64), float(radius), compare=False)


def prior_radius(spacing: float, reach_spacings: float = 10.0, floor: float = 1.0) -> float:
    """A session prior's radius on a map of reference ``spacing``: ``reach_spacings`` of them
    (a robot two references per frame for a few frames, and the place radius of 2.5), at
    least ``floor`` map units."""
    return max(floor, reach_spacings * spacing) if np.isfinite(spacing) else float("inf")


@dataclass(frozen=True)
class DescriptorRows:
    """The map's descriptor ids grouped by reference row: ``ids[start[r]:start[r + 1]]``
    are reference row r's (M + 1,) int64 starts, (N,) int64 ids."""

    start: np.ndarray
    ids: np.ndarray

    def of(self, rows: np.ndarray) -> np.ndarray:
        """(n,) int64 descriptor ids of the given reference rows."""
        if len(rows) == 0:
            return np.zeros(0, np.int64)
        return np.concatenate([self.ids[self.start[r] : self.start[r + 1]] for r in rows])


_ROWS: weakref.WeakKeyDictionary[object, DescriptorRows] = weakref.WeakKeyDictionary()
_ROWS_LOCK = threading.Lock()


def descriptor_rows(ref_map: ReferenceMap, row_of_image: np.ndarray, n_rows: int) -> DescriptorRows:
    """The map's descriptors grouped by reference row, made once per snapshot (a removed
    photo's descriptors belong to no row and are left out)."""
    with _ROWS_LOCK:
        got = _ROWS.get(ref_map)
    if got is not None:
        return got
    owner = np.asarray(ref_map.desc_image, np.int64)
    rows = np.where(
        owner < len(row_of_image), row_of_image[np.minimum(owner, len(row_of_image) - 1)], -1
    )
    keep = np.flatnonzero(rows >= 0)
    order = keep[np.argsort(rows[keep], kind="stable")]
    counts = np.bincount(rows[keep], minlength=n_rows)
    start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    got = DescriptorRows(start, order.astype(np.int64))
    with _ROWS_LOCK:
        _ROWS[ref_map] = got
    return got
