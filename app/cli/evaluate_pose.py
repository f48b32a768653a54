"""`python -m app evaluate pose`: the 6-DoF pose of query photos with true cameras."""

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
        help="query photos with a poses.csv of their true cameras "
        "(name,label,x,y,z,qw,qx,qy,qz,fx,fy,cx,cy)",
    )
    parser.add_argument("--out", required=True, type=Path, metavar="DIR", help="output folder")
    parser.add_argument(
        "--query-keypoints",
        type=int,
        default=None,
        help="query keypoints described for the pose (default: the service's)",
    )
    parser.add_argument(
        "--outside",
        type=Path,
        action="append",
        metavar="DIR",
        help="photos of places the map does not cover (any images under DIR; repeatable): "
        "the most PnP inliers chance reaches on them, and none may be posed",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def main(args: argparse.Namespace) -> int:
    from app.cli.user_errors import run_command

    return run_command(_run, args)


def _run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from tqdm import tqdm

    from app.evaluation.pose import evaluate_pose
    from app.evaluation.pose_chance import outside_files
    from app.localize.pose.estimate import PoseConfig
    from app.maps.importers import load_source
    from app.maps.store import open_map

    config = PoseConfig()
    if args.query_keypoints is not None:
        config = replace(config, query_keypoints=args.query_keypoints)
    ref_map = open_map(args.map)
    queries = load_source(args.queries, "csv")
    outside = outside_files(args.outside or [])
    with tqdm(total=len(queries.images), disable=args.no_progress, desc="pose") as bar:

        def progress(done: int, total: int) -> None:
            bar.update(done - bar.n)

        report = evaluate_pose(ref_map, queries, args.out, config, progress, outside)
    keys = ("position_error_median", "position_error_p90", "rotation_error_median_deg",
            "within_0_25m_2deg")  # fmt: skip
    for name, s in (("pose", report), ("retrieval", report["retrieval"])):
        print(f"{name:9s} " + "  ".join(f"{k} {s[k]}" for k in keys))
    print(
        f"covariance coverage_95 {report['coverage_95']} "
        f"coverage_95_orientation {report['coverage_95_orientation']}"
    )
    chance = report.get("outside")
    if chance:
        print(
            f"outside: {chance['n_photos']} photos, pnp_inliers_max {chance['pnp_inliers_max']}, "
            f"posed {chance['posed']} (floor {chance['floor']})"
        )
    print(
        f"{report['n_queries']} queries, pnp_failed {report['pnp_failed']}, "
        f"{report['query_ms_median']:.0f} ms/query; wrote {json.dumps(report['files'])} "
        f"to {args.out}"
    )
    if report.get("figures_missing"):
        print(f"note: {report['figures_missing']}", file=sys.stderr)
    return 0
