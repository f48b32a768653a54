"""Command line: `python -m app COMMAND ...`.

The command tree lives here; each leaf command names a target that owns its own flags:
``"pkg.module"`` means that module's ``add_arguments(parser)`` and ``main(args) -> int``;
``"pkg.module:name"`` means ``add_name_arguments(parser)`` and ``cmd_name(args) -> int`` in it,
so several commands can share one module. A top-level command may also be a group: then
``python -m app NAME ...`` runs the command itself and ``python -m app NAME SUB ...`` its
subcommand (``evaluate`` is the paper's comparison, ``evaluate places`` another evaluation).
Modules are imported only when their command runs (or for that command's ``--help``), so
``python -m app --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable, Sequence
from typing import Any

# (group, command) -> (module, one-line help). A group of None is a top-level command.
COMMANDS: dict[tuple[str | None, str], tuple[str, str]] = {
    (None, "serve"): ("app.api.serve", "serve the localization API with uvicorn"),
    (None, "warm"): (
        "app.api.fill_caches",
        "fill the kernel and bytecode caches: start the service once, localize one photo",
    ),
    (None, "openapi"): ("app.api.openapi_cmd", "write the OpenAPI spec (openapi/openapi.json)"),
    (None, "evaluate"): ("app.cli.evaluate", "run the paper's SURF / ICP-BP / EMD comparison"),
    ("evaluate", "pose"): ("app.cli.evaluate_pose", "6-DoF pose of photos with true cameras"),
    ("evaluate", "places"): (
        "app.cli.evaluate_places",
        "place recognition of photos with known positions (recall, precision, PR curve)",
    ),
    ("map", "build"): (
        "app.cli.maps:build",
        "build a map from a folder, .mat, COLMAP, Bundler, a ROS bag or GPS-tagged photos",
    ),
    ("map", "add"): ("app.cli.maps:add", "add one reference image to a map"),
    ("map", "remove"): ("app.cli.maps:remove", "remove one reference image from a map"),
    ("map", "rebuild"): ("app.cli.maps:rebuild", "re-extract every image of a map"),
    ("map", "calibrate"): (
        "app.cli.maps:calibrate",
        "measure a map's calibration again on its own photos (no re-extraction)",
    ),
    ("map", "info"): ("app.cli.maps:info", "print a map's manifest and counts"),
    ("map", "import-cameras"): (
        "app.cli.maps:import_cameras",
        "photos + K/R/C camera files (Strecha) -> a csv source with full cameras",
    ),
    ("map", "default"): ("app.cli.maps:default", "build (once) and print the embedded default map"),
    ("scene", "render"): ("app.cli.scene", "render the synthetic two-rounds scene"),
    ("bench", "surf"): ("app.bench.surf", "time our SURF against OpenCV's figures"),
    ("bench", "map"): ("app.bench.maps", "time render, build, add, load; ANN recall"),
    ("bench", "http"): ("app.bench.http", "end-to-end latency and throughput over loopback"),
    ("bench", "overload"): (
        "app.bench.overload",
        "peak RSS, 503s and latencies under N clients of big photos, beside a robot",
    ),
    ("bench", "working-size"): (
        "app.bench.working_size",
        "cost and localization quality of big photos per VPR_MAX_SIDE",
    ),
    ("bench", "pose"): ("app.bench.pose", "what the pose adds to POST /localize, side by side"),
    ("bench", "scale"): (
        "app.bench.scale",
        "maps of N references: RSS, disk, build, first-stage recall, HTTP p50, R@1",
    ),
    ("bench", "maps-serve"): (
        "app.bench.maps_serve",
        "two maps in one server: map A's p50 idle and while map B rebuilds, their ratio",
    ),
    ("bench", "sessions"): (
        "app.bench.sessions",
        "what a robot session adds to a frame: filter, in-memory and SQLite steps, memory",
    ),
    ("bench", "prior"): (
        "app.bench.prior",
        "what near=x,y,z&radius=R saves on a big map of look-alike copies, and its radius",
    ),
    ("bench", "knn"): (
        "app.bench.knn",
        "FAISS's exact k-NN of a photo's descriptors: pair by pair vs one matrix product",
    ),
    ("bench", "bags"): (
        "app.bench.bags",
        "maps from bags vs poses.csv: recognition, and a replay read back against its answers",
    ),
    ("client", "localize"): ("app.client:localize", "send one image to a server"),
    ("client", "replay"): ("app.client:replay", "play a folder of frames like a robot"),
    ("client", "replay-bag"): (
        "app.client.replay_bag",
        "play a ROS bag's frames like the robot; the answers as a ROS 2 bag of poses",
    ),
}

GROUP_HELP = {
    "map": "build and edit reference maps",
    "scene": "synthetic scenes",
    "bench": "benchmarks that print figures",
    "client": "clients of a running server",
}


def _wants_help_for(argv: Sequence[str], group: str | None, name: str) -> bool:
    """True when argv selects this command, so its module must be imported to add its flags."""
    words = [a for a in argv if not a.startswith("-")]
    if group is None:
        subcommands = {n for g, n in COMMANDS if g == name}
        return bool(words) and words[0] == name and (len(words) < 2 or words[1] not in subcommands)
    return len(words) >= 2 and words[0] == group and words[1] == name


def build_parser(argv: Sequence[str] = ()) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m app",
        description="Visual localization service: SURF features, FAISS maps, HTTP API.",
    )
    top = parser.add_subparsers(dest="command", metavar="COMMAND")
    top.required = True
    groups: dict[str, argparse._SubParsersAction] = {}
    leaves: dict[str, argparse.ArgumentParser] = {}
    for (group, name), (module, help_) in COMMANDS.items():
        if group is None:
            sub = leaves[name] = top.add_parser(name, help=help_, description=help_)
        else:
            if group not in groups:
                if group in leaves:  # a command that also has subcommands
                    gp = leaves[group]
                else:
                    gp = top.add_parser(
                        group, help=GROUP_HELP[group], description=GROUP_HELP[group]
                    )
                groups[group] = gp.add_subparsers(dest="subcommand", metavar="SUBCOMMAND")
                groups[group].required = group not in leaves
            sub = groups[group].add_parser(name, help=help_, description=help_)
        sub.set_defaults(_target=module)
        if _wants_help_for(argv, group, name):
            _resolve(module)[0](sub)
    return parser


def _resolve(target: str) -> tuple[Callable[..., Any], Callable[..., Any]]:
    """(add_arguments, main) of a command target, importing its module."""
    module_name, _, name = target.partition(":")
    module = importlib.import_module(module_name)
    if name:
        return getattr(module, f"add_{name}_arguments"), getattr(module, f"cmd_{name}")
    return module.add_arguments, module.main


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser(argv).parse_args(argv)
    run = _resolve(args._target)[1]
    try:
        return int(run(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
