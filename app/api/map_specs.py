"""Which maps a process serves, read from the settings: ``VPR_MAPS`` (several, by name) or the
one map of ``VPR_MAP`` (or the embedded default map).

``VPR_MAPS`` is either ``name=dir,name2=dir2`` (served in that order) or one folder whose
subfolders holding a ``manifest.json`` are the maps, named by their folder (in name order).
A name is 1-64 of ``A-Z a-z 0-9 . _ -``, starting with a letter or digit. Every mistake is a
``MapsSettingError`` saying which entry is wrong and how; ``python -m app serve`` prints it
and exits 2 before any server starts.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from app.settings import Settings

MAP_NAME = r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}"
_NAME_RE = re.compile(MAP_NAME)
MANIFEST = "manifest.json"  # what makes a folder a map (app.maps.generation.MANIFEST)
SYNTAX = "VPR_MAPS=name=dir,name2=dir2, or VPR_MAPS=FOLDER whose subfolders are maps"


class MapsSettingError(ValueError):
    """VPR_MAPS (or VPR_MAPS_READ_ONLY) cannot be served as written."""


@dataclass(frozen=True)
class MapSpec:
    """One map to serve: its name in ``?map=``, its folder (None: the embedded default map)
    and whether it is forced read-only (VPR_MAP_READ_ONLY, VPR_MAPS_READ_ONLY)."""

    name: str | None  # None: the single map, named by its manifest once loaded
    path: Path | None
    read_only: bool


def map_specs(settings: Settings) -> tuple[tuple[MapSpec, ...], bool]:
    """(the maps to serve, whether several are served by name); MapsSettingError when
    VPR_MAPS is malformed, names a folder without a map, or comes with VPR_MAP."""
    if settings.maps is None:
        if settings.maps_read_only:
            raise MapsSettingError("VPR_MAPS_READ_ONLY names maps of VPR_MAPS, which is not set")
        return (MapSpec(None, settings.map, settings.map_read_only),), False
    if settings.map is not None:
        raise MapsSettingError(
            "VPR_MAP and VPR_MAPS are both set; serve one map with VPR_MAP, or several with "
            "VPR_MAPS (it may name that map too)"
        )
    pairs = parse_maps(settings.maps)
    names = [name for name, _ in pairs]
    forced = _read_only_names(settings.maps_read_only, names)
    specs = tuple(
        MapSpec(name, path, settings.map_read_only or name in forced) for name, path in pairs
    )
    return specs, True


def parse_maps(value: str) -> list[tuple[str, Path]]:
    """[(name, folder)] of a VPR_MAPS value, each folder checked to hold a map."""
    text = value.strip()
    if not text:
        raise MapsSettingError(f"VPR_MAPS is empty; give {SYNTAX}")
    if "=" not in text:
        return _folder_of_maps(Path(text).expanduser())
    pairs: list[tuple[str, Path]] = []
    for entry in (e.strip() for e in text.split(",")):
        if not entry:
            raise MapsSettingError(f"VPR_MAPS={value!r} has an empty entry; give {SYNTAX}")
        name, sep, folder = (part.strip() for part in entry.partition("="))
        if not sep or not name or not folder:
            raise MapsSettingError(f"VPR_MAPS entry {entry!r} is not name=dir; give {SYNTAX}")
        pairs.append((check_name(name), _map_folder(name, Path(folder).expanduser())))
    _refuse_repeats(pairs)
    return pairs


def check_name(name: str) -> str:
    """The name itself; MapsSettingError when it is not a valid map name."""
    if not _NAME_RE.fullmatch(name):
        raise MapsSettingError(
            f"map name {name[:80]!r} is not 1-64 of A-Z a-z 0-9 . _ - (starting with a letter "
            "or a digit)"
        )
    return name


def _map_folder(name: str, folder: Path) -> Path:
    if not folder.is_dir():
        raise MapsSettingError(f"map {name!r}: {folder} is not a folder")
    if not (folder / MANIFEST).is_file():
        raise MapsSettingError(
            f"map {name!r}: no map at {folder} ({MANIFEST} missing); build one with "
            "`python -m app map build SOURCE --out MAPDIR`"
        )
    return folder


def _folder_of_maps(folder: Path) -> list[tuple[str, Path]]:
    if not folder.is_dir():
        raise MapsSettingError(f"VPR_MAPS={str(folder)!r} is not a folder; give {SYNTAX}")
    subs = sorted(p for p in folder.iterdir() if p.is_dir() and (p / MANIFEST).is_file())
    if not subs:
        raise MapsSettingError(
            f"VPR_MAPS={str(folder)!r} holds no map: none of its subfolders has a {MANIFEST}"
        )
    return [(check_name(p.name), p) for p in subs]


def _refuse_repeats(pairs: list[tuple[str, Path]]) -> None:
    """Two entries of one name, or two names of one folder (two writers of one map)."""
    seen: dict[str, str] = {}
    for name, folder in pairs:
        if name in seen.values():
            raise MapsSettingError(f"VPR_MAPS names map {name!r} twice; give each map one name")
        where = str(folder.resolve())
        if where in seen:
            raise MapsSettingError(
                f"VPR_MAPS serves {folder} as both {seen[where]!r} and {name!r}; serve a map "
                "once (copy its folder to serve it twice)"
            )
        seen[where] = name


def _read_only_names(value: str | None, names: list[str]) -> set[str]:
    forced = {n.strip() for n in (value or "").split(",") if n.strip()}
    unknown = sorted(forced - set(names))
    if unknown:
        raise MapsSettingError(
            f"VPR_MAPS_READ_ONLY names {', '.join(unknown)}, not served; served maps: "
            f"{', '.join(names)}"
        )
    return forced
