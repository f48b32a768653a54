"""``python -m app map build|add|remove|rebuild|info|default``.

Bad input (a malformed source, a damaged map, an unknown id) prints one line on stderr and
exits with status 2; there is no traceback for a user's mistake.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from app.cli.extract_flags import add_extract_flags, extract_config
from app.cli.source_flags import add_source_flags, source_options
from app.cli.user_errors import run_command


def _friendly(fn: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    @functools.wraps(fn)
    def run(args: argparse.Namespace) -> int:
        return run_command(fn, args, also=(FileNotFoundError,))

    return run


def _print(obj: Any) -> None:
    print(json.dumps(obj, indent=1, sort_keys=True, default=str))


def add_build_arguments(p: argparse.ArgumentParser) -> None:
    from app.maps.importers import FORMATS

    p.add_argument("source", type=Path, help="source folder (or a bag)")
    p.add_argument("--out", type=Path, required=True, help="map directory to create")
    p.add_argument("--format", choices=list(FORMATS), default=None, help="default: detected")
    p.add_argument("--name", default=None, help="map name (default: the source folder's)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing map at --out")
    p.add_argument(
        "--ray",
        default=os.environ.get("VPR_RAY_ADDRESS") or None,
        metavar="ADDRESS",
        help="describe the photos on this Ray cluster (host:port; pip install '.[cluster]'); "
        "default VPR_RAY_ADDRESS, else locally: the same map either way",
    )
    add_extract_flags(p, defaults=True)
    add_source_flags(p)


@_friendly
def cmd_build(args: argparse.Namespace) -> int:
    import time

    from app.describe.config import DEFAULT_PRESET, preset_config
    from app.localize.prepare import prepare_map
    from app.maps.importers import detect_format, load_source
    from app.progress import Reporter

    t0 = time.perf_counter()
    fmt = args.format or detect_format(args.source)
    with source_options(args, fmt) as options:
        source = load_source(args.source, fmt, **options)
        if "import" in source.meta:  # what a bag gave and what it left out, before the long part
            _print({"import": source.meta["import"]})
        snap = prepare_map(
            source,
            args.out,
            report=Reporter(bar=not args.quiet),
            config=extract_config(args, preset_config(DEFAULT_PRESET)),
            workers=args.workers,
            bar=not args.quiet,
            index_kind=args.index,
            overwrite=args.overwrite,
            name=args.name,
            ray_address=args.ray,
        )
    _print({**snap.info(), "seconds": round(time.perf_counter() - t0, 2)})
    return 0


def add_add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("map", type=Path, help="map directory")
    p.add_argument("image", type=Path, help="photo to add")
    for axis in "xyz":
        p.add_argument(f"--{axis}", type=float, required=True, help=f"camera centre {axis}")
    p.add_argument("--label", default="", help="free-form label")
    p.add_argument(
        "--round",
        type=int,
        default=0,
        help="acquisition round, e.g. 2 for a night round of the route (place recognition "
        "verifies the best references of each round)",
    )
    p.add_argument("--name", default=None, help="name in the map (default: the file name)")
    p.add_argument("--sequence", type=int, default=0, help="acquisition number (0: unknown)")
    p.add_argument(
        "--orientation",
        type=float,
        nargs=4,
        metavar=("QW", "QX", "QY", "QZ"),
        default=None,
        help="camera-to-world quaternion",
    )
    p.add_argument(
        "--intrinsics",
        type=float,
        nargs=4,
        metavar=("FX", "FY", "CX", "CY"),
        default=None,
        help="pixels of the photo; with --orientation its 3D points are triangulated",
    )


@_friendly
def cmd_add(args: argparse.Namespace) -> int:
    from app.localize.pose.camera import check_intrinsics
    from app.maps.writer import MapWriter

    writer = MapWriter(args.map)
    before = set(writer.snapshot.image_ids.tolist())
    snap = writer.add(
        args.image,
        (args.x, args.y, args.z),
        label=args.label,
        name=args.name,
        sequence=args.sequence,
        round=args.round,
        orientation=args.orientation,
        intrinsics=None if args.intrinsics is None else check_intrinsics(tuple(args.intrinsics)),
    )
    (new_id,) = set(snap.image_ids.tolist()) - before
    rec = snap.image(new_id)
    _print(
        {
            "id": rec.id,
            "name": rec.name,
            "n_keypoints": rec.n_keypoints,
            "generation": snap.generation,
            "images": len(snap.image_ids),
        }
    )
    return 0


def add_remove_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("map", type=Path, help="map directory")
    p.add_argument("id", type=int, help="image id (see `map info --images`)")


@_friendly
def cmd_remove(args: argparse.Namespace) -> int:
    from app.maps.writer import MapWriter

    snap = MapWriter(args.map).remove(args.id)
    _print({"removed": args.id, "generation": snap.generation, "images": len(snap.image_ids)})
    return 0


def add_rebuild_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("map", type=Path, help="map directory")
    add_extract_flags(p, defaults=False)


@_friendly
def cmd_rebuild(args: argparse.Namespace) -> int:
    from app.localize.prepare import rebuild_map
    from app.maps.writer import MapWriter

    writer = MapWriter(args.map)
    config = extract_config(args, writer.snapshot.extract_config)
    snap = rebuild_map(
        writer, config=config, workers=args.workers, bar=not args.quiet, index_kind=args.index
    )
    _print(snap.info())
    return 0


def add_calibrate_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("map", type=Path, help="map directory")


@_friendly
def cmd_calibrate(args: argparse.Namespace) -> int:
    """Measure the map's calibration again on its own photos (no re-extraction): what a map
    built by an earlier version lacks, e.g. the confidence table of its place answers."""
    from app.localize.calibration import calibrate_map
    from app.maps.calibration_meta import MapCalibration
    from app.maps.writer import MapWriter

    writer = MapWriter(args.map)
    calibrate_map(writer)
    cal = MapCalibration.of(writer.snapshot.meta)
    _print(
        {
            "map": writer.snapshot.name,
            "calibration_version": cal.version,
            "current": cal.current,
            "confidence_table": cal.confidence_table is not None,
            "place_extent": cal.place_extent,
        }
    )
    return 0 if cal.current else 1


def add_info_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("map", type=Path, help="map directory")
    p.add_argument("--images", action="store_true", help="also list every image")


@_friendly
def cmd_info(args: argparse.Namespace) -> int:
    from app.maps.store import open_map

    snap = open_map(args.map)
    out = snap.info()
    if args.images:
        out["image_list"] = [
            {
                "id": r.id,
                "name": r.name,
                "label": r.label,
                "position": r.position.tolist(),
                "sequence": r.sequence,
                "round": r.round,
                "n_keypoints": r.n_keypoints,
            }
            for r in snap.images()
        ]
    _print(out)
    return 0


def add_default_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--index-dir", type=Path, default=None, help="default: the project's index/")


@_friendly
def cmd_default(args: argparse.Namespace) -> int:
    from app.localize.prepare import ensure_default_map
    from app.maps.store import open_map

    path = ensure_default_map(args.index_dir, bar=True)
    _print(open_map(path, verify=False).info())
    return 0


def add_import_cameras_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("source", type=Path, help="photos (in SOURCE/images or SOURCE) + .camera files")
    p.add_argument("--out", type=Path, required=True, help="csv source folder to write")
    p.add_argument("--width", type=int, default=None, help="downscale photos to this width")
    p.add_argument("--every", type=int, default=1, help="keep every n-th photo (default 1)")
    p.add_argument("--offset", type=int, default=0, help="first photo kept (0-based)")


@_friendly
def cmd_import_cameras(args: argparse.Namespace) -> int:
    from app.maps.importers.camera_files import convert

    names = convert(args.source, args.out, args.width, args.every, args.offset)
    _print({"out": str(args.out), "photos": names})
    return 0
