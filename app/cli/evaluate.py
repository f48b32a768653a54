"""`python -m app evaluate`: the paper's SURF / ICP-BP / EMD comparison on a map."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--map", required=True, type=Path, metavar="MAPDIR", help="map folder")
    parser.add_argument(
        "--backends",
        default="surf,icp_bp,emd",
        help="comma-separated backends to compare (default: surf,icp_bp,emd)",
    )
    parser.add_argument("--out", required=True, type=Path, metavar="DIR", help="output folder")
    parser.add_argument(
        "--queries",
        type=Path,
        default=None,
        metavar="SOURCE",
        help="query photos with known poses (any source `map build` reads); default: the "
        "map's odd-numbered photos against its even-numbered ones",
    )
    parser.add_argument(
        "--radius",
        type=float,
        action="append",
        default=None,
        help="Table 7 radius in map units (repeatable; default 1.5, 3 and 6 query spacings)",
    )
    parser.add_argument(
        "--figure-query", type=int, default=None, help="query index of Figures 14-16"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def main(args: argparse.Namespace) -> int:
    from app.errors import VprError

    try:
        return _run(args)
    except (VprError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def _run(args: argparse.Namespace) -> int:
    import importlib.util

    from tqdm import tqdm

    if importlib.util.find_spec("matplotlib") is None:
        raise ValueError(
            "the comparison draws its figures with matplotlib, which this install leaves out; "
            "pip install 'vpr-localize[figures]'"
        )

    from app.evaluation import run_comparison
    from app.maps.store import open_map

    backends = [b.strip() for b in str(args.backends).split(",") if b.strip()]
    ref_map = open_map(args.map)
    queries = None
    if args.queries is not None:
        from app.maps.importers import load_source

        queries = load_source(args.queries)
    with tqdm(total=100, unit="%", disable=args.no_progress, desc="evaluate") as bar:

        def progress(fraction: float) -> None:
            bar.update(round(100 * fraction) - bar.n)

        report = run_comparison(
            ref_map,
            backends,
            args.out,
            progress=progress,
            queries=queries,
            radii=args.radius,
            figure_query=args.figure_query,
        )
    for name, s in report["backends"].items():
        print(
            f"{name:7s} N1 {s['n1']}/{s['n_queries']} ({100 * s['n1_accuracy']:.2f}%)  "
            f"N1+N2 {s['n1_n2']} ({100 * s['n1_n2_accuracy']:.2f}%)  "
            f"best averages {s['best_average_counts']}  "
            f"{s['query_ms_mean']:.2f} ms/query (median {s['query_ms_median']:.2f})"
        )
    print(f"wrote {len(report['files'])} files to {args.out}: {json.dumps(report['files'])}")
    return 0
