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
        "--figure-query",
        type=int,
        default=None,
        help="query index of Figures 14-16 (default: the paper's image 101 when it is a query)",
    )
    parser.add_argument(
        "--icp-variants",
        default="algorithm1",
        help="extra ICP-BP runs by salient-point method, comma-separated (default: algorithm1, "
        "the paper's Algorithm 1, beside the service's thinning; 'none' for none)",
    )
    parser.add_argument(
        "--icp-max-points",
        default=None,
        metavar="N",
        help="cap of each ICP-BP point set (default 64; 'none' = no cap)",
    )
    parser.add_argument(
        "--icp-tau", type=float, default=None, help="ICP-BP deletion/insertion cost (default 5)"
    )
    parser.add_argument(
        "--outside",
        type=Path,
        default=None,
        metavar="DIR",
        help="photos of places the map does not cover, to count refusals on (a flat grey and "
        "a noise frame are always added)",
    )
    parser.add_argument("--no-refusal", action="store_true", help="skip the refusal counts")
    parser.add_argument(
        "--versus",
        type=Path,
        default=None,
        metavar="DIR",
        help="an earlier comparison's output folder to set beside this one (e.g. the same "
        "scene rendered with the photometric jitter off)",
    )
    parser.add_argument("--label", default="this map", help="this run's name beside --versus")
    parser.add_argument(
        "--versus-label", default="other map", help="the --versus run's name in the tables"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def main(args: argparse.Namespace) -> int:
    from app.cli.user_errors import run_command

    return run_command(_run, args)


def _run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from app.evaluation import run_comparison
    from app.maps.store import open_map

    backends = [b.strip() for b in str(args.backends).split(",") if b.strip()]
    variants = [v.strip() for v in str(args.icp_variants).split(",") if v.strip()]
    variants = [] if variants == ["none"] else variants
    icp_options: dict[str, object] = {}
    if args.icp_max_points is not None:
        cap = str(args.icp_max_points).lower()
        if cap != "none" and not cap.isdigit():
            raise ValueError(f"--icp-max-points must be an integer or 'none', got {cap!r}")
        icp_options["max_points"] = None if cap == "none" else int(cap)
    if args.icp_tau is not None:
        icp_options["tau"] = float(args.icp_tau)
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
            icp_variants=variants,
            icp_options=icp_options,
            outside=args.outside,
            refusals=not args.no_refusal,
            versus=args.versus,
            labels=(args.label, args.versus_label),
        )
    for name, s in report["backends"].items():
        print(
            f"{name:17s} N1 {s['n1']}/{s['n_queries']} ({100 * s['n1_accuracy']:.2f}%)  "
            f"N1+N2 {s['n1_n2']} ({100 * s['n1_n2_accuracy']:.2f}%)  "
            f"best averages {s['best_average_counts']}  "
            f"{s['query_ms_mean']:.2f} ms/query (median {s['query_ms_median']:.2f})"
        )
    for name, r in report.get("refusal", {}).get("backends", {}).items():
        print(
            f"{name:7s} refused {r['outside_refused']}/{len(report['refusal']['outside_photos'])} "
            f"outside photos, {r['own_refused']}/{r['own_queries']} of the map's own queries"
        )
    print(f"wrote {len(report['files'])} files to {args.out}: {json.dumps(report['files'])}")
    if report.get("figures_missing"):
        print(f"note: {report['figures_missing']}", file=sys.stderr)
    return 0
