"""Importer: photos whose EXIF carries a GPS position (phones, drones, survey cameras).

Layout: the photos in ``DIR/images/`` (or ``DIR``), taken in name order. Each photo's GPS IFD
gives latitude, longitude (degrees, minutes, seconds with their N/S, E/W references) and
altitude (with its above/below reference; taken as the height of the map's frame, as
written); positions are ENU metres about ``origin`` (default: the first photo's fix), and
the map carries that origin, so its answers come with WGS84 ``geo`` positions (``app.geo``).
A photo without a GPS fix (no GPS tags, a position that is not a number, or GPSStatus V,
"measurement void") is refused by name: nothing is left out silently.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from app.errors import InvalidSource
from app.geo import GeoOrigin
from app.maps.importers.common import IMAGE_SUFFIXES, image_dir
from app.maps.model import MapSource, SourceImage

GPS_IFD = 0x8825
# GPS IFD tags (EXIF 2.32, sec. 4.6.6)
LAT_REF, LAT, LON_REF, LON, ALT_REF, ALT, STATUS = 1, 2, 3, 4, 5, 6, 9


def _degrees(dms: Any, ref: Any, positive: str, where: str) -> float:
    try:
        d, m, s = (float(v) for v in dms)
    except (TypeError, ValueError, ZeroDivisionError):
        raise InvalidSource(
            f"{where}: GPS coordinate {dms!r} is not degrees, minutes, seconds"
        ) from None
    value = d + m / 60.0 + s / 3600.0
    if not math.isfinite(value):
        raise InvalidSource(f"{where}: GPS position is not a number ({dms!r})")
    ref = ref.decode() if isinstance(ref, bytes) else str(ref or positive)
    return -value if ref.strip().upper() not in (positive, "") else value


def read_fix(path: Path) -> tuple[float, float, float]:
    """(lat, lon, alt) of a photo's EXIF GPS; InvalidSource naming the photo without one."""
    from PIL import Image, UnidentifiedImageError

    where = path.name
    try:
        with Image.open(path) as img:
            gps = dict(img.getexif().get_ifd(GPS_IFD))
    except (OSError, UnidentifiedImageError) as exc:
        raise InvalidSource(f"{where}: not a readable photo ({exc})") from None
    if not gps or LAT not in gps or LON not in gps:
        raise InvalidSource(f"{where}: no GPS position in its EXIF (GPS without a fix)")
    status = gps.get(STATUS)
    status = status.decode() if isinstance(status, bytes) else status
    if str(status or "A").strip().upper() == "V":
        raise InvalidSource(f"{where}: its GPS says the measurement is void (GPSStatus V, no fix)")
    lat = _degrees(gps[LAT], gps.get(LAT_REF), "N", where)
    lon = _degrees(gps[LON], gps.get(LON_REF), "E", where)
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise InvalidSource(f"{where}: GPS position ({lat}, {lon}) is outside the globe")
    alt = 0.0
    if ALT in gps:
        try:
            alt = float(gps[ALT])
        except (TypeError, ValueError, ZeroDivisionError):
            alt = math.nan
        if not math.isfinite(alt):
            raise InvalidSource(f"{where}: GPS altitude {gps[ALT]!r} is not a number")
        below = gps.get(ALT_REF, 0)
        below = below[0] if isinstance(below, bytes) and below else below
        alt = -alt if int(below or 0) == 1 else alt
    return lat, lon, alt


def load(root: Path | str, origin: GeoOrigin | None = None) -> MapSource:
    """Read a folder of GPS-tagged photos (see the module docstring)."""
    root = Path(root)
    if not root.is_dir():
        raise InvalidSource(f"{root}: source folder not found")
    folder = image_dir(root)
    photos = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not photos:
        raise InvalidSource(f"{folder}: no photos ({', '.join(IMAGE_SUFFIXES)})")
    fixes = [read_fix(p) for p in photos]
    origin = origin or GeoOrigin(*fixes[0])
    images = tuple(
        SourceImage(
            name=p.name,
            path=p,
            position=origin.to_enu(*fix),
            label="",
            sequence=n,
        )  # fmt: skip
        for n, (p, fix) in enumerate(zip(photos, fixes, strict=True), start=1)
    )
    return MapSource(images=images, name=root.name, meta={"geo_origin": origin.to_meta()})
