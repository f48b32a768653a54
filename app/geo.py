"""The globe: WGS84 geodetic coordinates, Earth-centred ECEF and a map's local ENU frame.

A map may carry a geodetic origin (``GeoOrigin``: WGS84 latitude, longitude in degrees and
ellipsoidal height in metres); its world frame is then East-North-Up about that origin, in
metres (x east, y north, z up). ``to_enu`` and ``to_geodetic`` carry positions between the
two, exactly (closed form both ways); ``enu_orientation`` gives a camera's orientation in the
ENU frame at its own position (OGC GeoPose's local tangent plane), which drifts from the
map's frame by the angle the two tangent planes make (about 0.009 degrees per km).

Formulas: the geodetic-to-ECEF map of the ellipsoid (e.g. Hofmann-Wellenhof et al., GNSS,
2008, sec. 10.2.1); ECEF-to-geodetic in the closed form of Heikkinen (1982) as given by Zhu
(1994, IEEE TAES 30(3)), exact to well under a millimetre at terrestrial heights; ENU the
rotation of the tangent plane (sec. 10.2.2). Everything is float64.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

# WGS84 (NIMA TR8350.2): semi-major axis and flattening define the ellipsoid.
A = 6378137.0
F = 1.0 / 298.257223563
B = A * (1.0 - F)
E2 = F * (2.0 - F)  # first eccentricity squared
EP2 = E2 / (1.0 - E2)  # second eccentricity squared

META_KEY = "geo_origin"


def geodetic_to_ecef(lat: float, lon: float, h: float) -> np.ndarray:
    """(3,) float64 ECEF metres of a WGS84 latitude, longitude (degrees) and height (m)."""
    phi, lam = math.radians(lat), math.radians(lon)
    s, c = math.sin(phi), math.cos(phi)
    n = A / math.sqrt(1.0 - E2 * s * s)  # prime vertical radius of curvature
    return np.array(
        [(n + h) * c * math.cos(lam), (n + h) * c * math.sin(lam), (n * (1.0 - E2) + h) * s]
    )


def ecef_to_geodetic(xyz: np.ndarray) -> tuple[float, float, float]:
    """(lat, lon in degrees, h in metres) of an ECEF point (3,), Heikkinen's closed form."""
    x, y, z = (float(v) for v in np.asarray(xyz, np.float64).reshape(3))
    p = math.hypot(x, y)
    lon = math.degrees(math.atan2(y, x))
    if p < 1e-6:  # on the polar axis: the formula divides by p
        return (90.0 if z >= 0 else -90.0), 0.0, abs(z) - B
    f_ = 54.0 * B * B * z * z
    g = p * p + (1.0 - E2) * z * z - E2 * (A * A - B * B)
    c = E2 * E2 * f_ * p * p / (g * g * g)
    s = (1.0 + c + math.sqrt(c * c + 2.0 * c)) ** (1.0 / 3.0)
    k = s + 1.0 + 1.0 / s
    pp = f_ / (3.0 * k * k * g * g)
    q = math.sqrt(1.0 + 2.0 * E2 * E2 * pp)
    r0 = -(pp * E2 * p) / (1.0 + q) + math.sqrt(
        max(
            0.5 * A * A * (1.0 + 1.0 / q)
            - pp * (1.0 - E2) * z * z / (q * (1.0 + q))
            - 0.5 * pp * p * p,
            0.0,
        )
    )
    u = math.hypot(p - E2 * r0, z)
    v = math.sqrt((p - E2 * r0) ** 2 + (1.0 - E2) * z * z)
    z0 = B * B * z / (A * v)
    h = u * (1.0 - B * B / (A * v))
    lat = math.degrees(math.atan2(z + EP2 * z0, p))
    return lat, lon, h


def enu_rotation(lat: float, lon: float) -> np.ndarray:
    """(3, 3) float64 R with rows east, north, up at (lat, lon): ENU = R @ (ECEF - origin)."""
    phi, lam = math.radians(lat), math.radians(lon)
    sp, cp, sl, cl = math.sin(phi), math.cos(phi), math.sin(lam), math.cos(lam)
    return np.array([[-sl, cl, 0.0], [-sp * cl, -sp * sl, cp], [cp * cl, cp * sl, sp]])


def _finite(name: str, value: float, lo: float, hi: float) -> float:
    v = float(value)
    if not math.isfinite(v) or not lo <= v <= hi:
        raise ValueError(f"{name} must be a finite number in [{lo:g}, {hi:g}], got {value!r}")
    return v


@dataclass(frozen=True)
class GeoOrigin:
    """A map's geodetic origin: WGS84 lat, lon (degrees), alt (metres above the ellipsoid);
    the map's world frame is ENU about it, in metres."""

    lat: float
    lon: float
    alt: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "lat", _finite("latitude", self.lat, -90.0, 90.0))
        object.__setattr__(self, "lon", _finite("longitude", self.lon, -180.0, 180.0))
        object.__setattr__(self, "alt", _finite("altitude", self.alt, -1e5, 1e7))

    @property
    def ecef(self) -> np.ndarray:
        """(3,) float64 the origin in ECEF."""
        return geodetic_to_ecef(self.lat, self.lon, self.alt)

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) float64 ECEF-to-ENU rotation at the origin."""
        return enu_rotation(self.lat, self.lon)

    def to_enu(self, lat: float, lon: float, h: float) -> np.ndarray:
        """(3,) float64 ENU metres (x east, y north, z up) of a WGS84 position."""
        return self.rotation @ (geodetic_to_ecef(lat, lon, h) - self.ecef)

    def to_geodetic(self, enu: np.ndarray) -> tuple[float, float, float]:
        """(lat, lon, h) of a (3,) ENU position of this frame."""
        ecef = self.rotation.T @ np.asarray(enu, np.float64).reshape(3) + self.ecef
        return ecef_to_geodetic(ecef)

    def enu_orientation(self, enu: np.ndarray, R_map: np.ndarray) -> np.ndarray:
        """(3, 3) a rotation given in the map's frame (e.g. camera-to-map) expressed in the ENU
        frame of the tangent plane at ``enu`` itself (camera-to-local-ENU)."""
        lat, lon, _ = self.to_geodetic(enu)
        return enu_rotation(lat, lon) @ self.rotation.T @ np.asarray(R_map, np.float64)

    def to_meta(self) -> dict[str, Any]:
        """The map meta entry (``meta["geo_origin"]``)."""
        return {"lat": self.lat, "lon": self.lon, "alt": self.alt, "frame": "ENU"}

    @classmethod
    def of(cls, meta: dict[str, Any] | None) -> GeoOrigin | None:
        """The origin a map's meta carries, None when it has none."""
        doc = (meta or {}).get(META_KEY)
        if not doc:
            return None
        return cls(float(doc["lat"]), float(doc["lon"]), float(doc.get("alt", 0.0)))

    @classmethod
    def parse(cls, text: str) -> GeoOrigin:
        """``LAT,LON[,ALT]`` (degrees, metres); ValueError saying what is wrong."""
        parts = [p.strip() for p in str(text).split(",")]
        if len(parts) not in (2, 3):
            raise ValueError(f"a geodetic origin is LAT,LON[,ALT], got {text!r}")
        try:
            values = [float(p) for p in parts]
        except ValueError:
            raise ValueError(
                f"a geodetic origin is LAT,LON[,ALT] in numbers, got {text!r}"
            ) from None
        return cls(*values)
