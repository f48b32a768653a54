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
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def main(args: argparse.Namespace) -> int:
    from app.errors import VprError

    try:
        return _run(args)
    except (VprError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def _run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from app.evaluation.places import evaluate_places
    from app.maps.importers import load_source
    from app.maps.store import open_map

    ref_map = open_map(args.map)
    queries = load_source(args.queries, "csv")
    with tqdm(total=len(queries.images), disable=args.no_progress, desc="places") as bar:

        def progress(done: int, total: int) -> None:
            bar.update(done - bar.n)

        report = evaluate_places(ref_map, queries, args.tolerance, args.out, args.backend, progress)
    print(json.dumps(report))
    print(f"wrote report.json, queries.csv, precision_recall.png, report.md to {args.out}")
    return 0
