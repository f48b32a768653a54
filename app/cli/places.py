"""`python -m app evaluate places --map M --queries DIR --tolerance T --out OUT [--session]`."""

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
        help="query photos with poses.csv (name,label,x,y,z), played in name order",
    )
    parser.add_argument(
        "--tolerance",
        type=float,
        required=True,
        help="an answer is right within this distance of the query's position (map units)",
    )
    parser.add_argument("--out", required=True, type=Path, metavar="DIR", help="output folder")
    parser.add_argument(
        "--session",
        action="store_true",
        help="also play the queries as one robot session: track recall/precision, "
        "kidnapping (first half, then the last fifth) and, with --outside, a lost robot",
    )
    parser.add_argument(
        "--outside",
        type=Path,
        default=None,
        metavar="DIR",
        help="photos of places the map does not cover (name order), for the lost robot",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def main(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from app.errors import VprError
    from app.evaluation.places import IMAGE_SUFFIXES, evaluate_places, localize_all
    from app.maps.importers import load_source
    from app.maps.store import open_map

    try:
        ref_map = open_map(args.map)
        source = load_source(args.queries)
    except VprError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    images = sorted(source.images, key=lambda im: im.name)
    outside = []
    if args.outside is not None:
        if not args.outside.is_dir():
            print(f"error: no folder {args.outside}", file=sys.stderr)
            return 2
        outside = sorted(p for p in args.outside.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    paths = [im.path for im in images]
    bar = tqdm(total=len(paths), desc="localize", disable=args.no_progress)
    try:
        results = localize_all(ref_map, paths, progress=lambda i: bar.update(1))
    except VprError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    finally:
        bar.close()
    import numpy as np

    truth = np.stack([im.position for im in images])
    report = evaluate_places(ref_map, results, truth, args.tolerance)
    if args.session:
        from app.cli.places_session import evaluate_session

        queries = [(im.name, Path(im.path), np.asarray(im.position, float)) for im in images]
        bar = tqdm(desc="sessions", disable=args.no_progress)

        def step(done: int, total: int) -> None:
            bar.total = total
            bar.update(done - bar.n)

        try:
            report.update(
                evaluate_session(
                    ref_map, args.map, queries, args.tolerance, args.out, outside, progress=step
                )
            )
        finally:
            bar.close()
    report["map"] = str(args.map)
    report["queries"] = str(args.queries)
    if args.outside is not None:
        report["outside"] = str(args.outside)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    keys = ("recall_at_1", "recall_at_5", "precision", "track_recall_at_1", "track_precision")
    print(json.dumps({k: report[k] for k in keys if k in report}))
    return 0
