"""`python -m app evaluate places`: place recognition of photos with known positions."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--map", required=True, type=Path, metavar="MAPDIR", help="map folder")
    parser.add_argument(
        "--queries",
        required=True,
        type=Path,
        metavar="DIR",
        help="query photos with a poses.csv of their true positions (name,label,x,y,z[,...])",
    )
    parser.add_argument(
        "--tolerance",
        required=True,
        type=float,
        metavar="T",
        help="a query is recognised when its top match lies within T map units of it",
    )
    parser.add_argument("--out", required=True, type=Path, metavar="DIR", help="output folder")
    parser.add_argument("--backend", default="surf", help="backend to localize with (surf)")
    parser.add_argument(
        "--session",
        action="store_true",
        help="also send the queries in name order as one robot session over HTTP and report "
        "the tracked answers (track_recall_at_1, track_precision), a kidnapped robot (first "
        "half, then the last fifth) and, with --outside, a robot that leaves the map",
    )
    parser.add_argument(
        "--outside",
        type=Path,
        default=None,
        metavar="DIR",
        help="with --session: photos of places the map does not cover (name order)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def main(args: argparse.Namespace) -> int:
    from app.cli.user_errors import run_command

    return run_command(_run, args)


def _outside(folder: Path | None) -> list[Path]:
    """Photos of places the map does not cover, in name order (ValueError: not a folder)."""
    if folder is None:
        return []
    from app.client import IMAGE_SUFFIXES

    if not folder.is_dir():
        raise ValueError(f"--outside: no folder {folder}")
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)


def _run(args: argparse.Namespace) -> int:
    import numpy as np
    from tqdm import tqdm

    from app.evaluation.places import evaluate_places
    from app.maps.importers import load_source
    from app.maps.store import open_map

    outside = _outside(args.outside)
    if outside and not args.session:
        raise ValueError("--outside is for --session (a robot that leaves the map)")
    ref_map = open_map(args.map)
    queries = load_source(args.queries, "csv")
    with tqdm(total=len(queries.images), disable=args.no_progress, desc="places") as bar:

        def progress(done: int, total: int) -> None:
            bar.update(done - bar.n)

        report = evaluate_places(ref_map, queries, args.tolerance, args.out, args.backend, progress)
    if args.session:
        from app.cli.places_session import evaluate_session, session_markdown

        images = sorted(queries.images, key=lambda im: im.name)
        walk = [(im.name, Path(im.path), np.asarray(im.position, np.float64)) for im in images]
        with tqdm(disable=args.no_progress, desc="sessions") as bar:

            def step(done: int, total: int) -> None:
                bar.total = total
                bar.update(done - bar.n)

            report |= evaluate_session(
                ref_map, args.map, walk, args.tolerance, Path(args.out), outside,
                backend=args.backend, progress=step,
            )  # fmt: skip
        out = Path(args.out)
        (out / "report.json").write_text(json.dumps(report, indent=1) + "\n")
        with open(out / "report.md", "a") as f:
            f.write(session_markdown(report))
    print(json.dumps(report))
    if report.get("figures_missing"):
        print(f"note: {report['figures_missing']}", file=sys.stderr)
        print(f"wrote report.json, queries.csv, report.md to {args.out}")
    else:
        print(f"wrote report.json, queries.csv, precision_recall.png, report.md to {args.out}")
    return 0
