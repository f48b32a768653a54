"""``--format exif-gps``: photos with EXIF GPS positions, in ENU about an origin, and the
photos that have no fix."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image
from PIL.TiffImagePlugin import IFDRational

from app.errors import InvalidSource
from app.geo import GeoOrigin
from app.maps.importers import load_source
from app.maps.importers.exif_gps import read_fix


def dms(value: float) -> tuple[float, float, float]:
    """Degrees, minutes, seconds of |value| (what a camera writes)."""
    v = abs(value)
    d = int(v)
    m = int((v - d) * 60)
    return float(d), float(m), round((v - d - m / 60.0) * 3600.0, 6)


def tag(src: Path, dst: Path, lat: float, lon: float, alt: float, **extra: Any) -> Path:
    """Copy photo ``src`` to ``dst`` (JPEG) with a GPS IFD."""
    img = Image.open(src).convert("RGB")
    exif = Image.Exif()
    gps = exif.get_ifd(0x8825)
    gps.update(
        {
            1: "N" if lat >= 0 else "S",
            2: dms(lat),
            3: "E" if lon >= 0 else "W",
            4: dms(lon),
            5: b"\x01" if alt < 0 else b"\x00",
            6: abs(alt),
        }  # fmt: skip
    )
    gps.update(extra)
    dst.parent.mkdir(parents=True, exist_ok=True)
    img.save(dst, exif=exif, quality=95)
    return dst


def test_positions_in_enu_about_the_first_fix(small_scene_dir: Path, tmp_path: Path) -> None:
    photos = sorted((small_scene_dir / "images").glob("*.png"))[:3]
    spots = [(-27.4775, 153.0280, 25.0), (-27.4776, 153.0281, 26.5), (-27.4777, 153.0279, -3.0)]
    for i, (p, s) in enumerate(zip(photos, spots, strict=True)):
        tag(p, tmp_path / "src" / "images" / f"p{i}.jpg", *s)
    src = load_source(tmp_path / "src", "exif-gps")
    origin = GeoOrigin.of(src.meta)
    assert origin is not None
    fixes = [read_fix(im.path) for im in src.images]
    assert (origin.lat, origin.lon, origin.alt) == pytest.approx(fixes[0])
    np.testing.assert_allclose(src.images[0].position, 0.0, atol=1e-9)
    for im, fix, spot in zip(src.images, fixes, spots, strict=True):
        assert fix == pytest.approx(spot, abs=1e-7)  # what the EXIF holds
        back = origin.to_geodetic(im.position)
        # ENU and back: well under a millimetre (1e-10 degrees are 0.01 mm)
        assert back[:2] == pytest.approx(fix[:2], abs=1e-10)
        assert back[2] == pytest.approx(fix[2], abs=1e-6)
    # 11 m south of the origin per 1e-4 degree of latitude; -3 m is below sea level (ref 1)
    assert src.images[1].position[1] == pytest.approx(-11.07, abs=0.05)
    assert src.images[2].position[2] == pytest.approx(-28.0, abs=0.01)


def test_a_stated_origin(small_scene_dir: Path, tmp_path: Path) -> None:
    photo = sorted((small_scene_dir / "images").glob("*.png"))[0]
    tag(photo, tmp_path / "src" / "a.jpg", 48.1374, 11.5755, 519.0)
    origin = GeoOrigin(48.1373, 11.5755, 519.0)
    src = load_source(tmp_path / "src", "exif-gps", origin=origin)
    assert src.meta["geo_origin"] == origin.to_meta()
    assert src.images[0].position[1] == pytest.approx(11.12, abs=0.05)


@pytest.mark.parametrize(
    ("extra", "drop", "message"),
    [
        ({9: "V"}, (), "measurement is void"),
        ({}, (2,), "no GPS position"),
        # a zero denominator is how a NaN is written in EXIF's rationals
        ({2: (IFDRational(0, 0), 0.0, 0.0)}, (), "not a number"),
        ({6: IFDRational(5, 0)}, (), "altitude"),
    ],
)
def test_photos_without_a_fix_are_refused_by_name(
    small_scene_dir: Path, tmp_path: Path, extra: dict, drop: tuple, message: str
) -> None:
    photo = sorted((small_scene_dir / "images").glob("*.png"))[0]
    tag(photo, tmp_path / "src" / "good.jpg", 1.0, 2.0, 3.0)
    bad = tag(photo, tmp_path / "src" / "nofix.jpg", 1.0, 2.0, 3.0)
    img = Image.open(bad)
    exif = img.getexif()
    gps = exif.get_ifd(0x8825)
    gps.update(extra)
    for k in drop:
        del gps[k]
    img.convert("RGB").save(bad, exif=exif)
    with pytest.raises(InvalidSource, match=f"nofix.jpg: .*{message}"):
        load_source(tmp_path / "src", "exif-gps")


def test_a_photo_without_exif(small_scene_dir: Path, tmp_path: Path) -> None:
    photo = sorted((small_scene_dir / "images").glob("*.png"))[0]
    (tmp_path / "src").mkdir()
    Image.open(photo).save(tmp_path / "src" / "plain.png")
    with pytest.raises(InvalidSource, match="plain.png: no GPS position"):
        load_source(tmp_path / "src", "exif-gps")
