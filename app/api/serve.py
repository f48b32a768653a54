"""`python -m app serve [--map MAPDIR] [--host HOST] [--port PORT]`: run the API.

The address defaults to VPR_HOST and VPR_PORT (127.0.0.1:8000); the flags win over them.
Several maps are served with VPR_MAPS (``app.api.map_specs``), checked before any server
starts: a value that cannot be served prints what is wrong and exits 2.
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

from app.settings import Settings


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--map", help="map directory (default: VPR_MAP, else the default map)")
    parser.add_argument(
        "--host", default=None, help="address to bind (default VPR_HOST, else 127.0.0.1)"
    )
    parser.add_argument("--port", type=int, default=None, help="port (default VPR_PORT, else 8000)")
    parser.add_argument(
        "--workers", type=int, default=None, help="worker processes (default VPR_WORKERS or 1)"
    )
    parser.add_argument("--log-level", default=None, help="log level (default VPR_LOG_LEVEL)")


def configure_logging(level: str) -> None:
    """Plain message lines: the access log's messages are already one JSON object each."""
    logging.basicConfig(level=level.upper(), format="%(message)s")
    # FAISS's loader logs every CPU-specific build it tries at INFO; only its outcome matters.
    logging.getLogger("faiss.loader").setLevel(logging.WARNING)


def uvicorn_options() -> dict[str, Any]:
    """What every server of this app runs with, the tests' included: the h11 protocol with
    read deadlines (VPR_READ_TIMEOUT_S, ``app.api.protocol``)."""
    from app.api.protocol import DeadlineH11Protocol

    return {"http": DeadlineH11Protocol, "timeout_keep_alive": 5}


def main(args: argparse.Namespace) -> int:
    import uvicorn

    if args.map and not (Path(args.map) / "manifest.json").is_file():
        print(f"no map at {args.map} (manifest.json missing); build one with "
              "`python -m app map build SOURCE --out MAPDIR`", file=sys.stderr)  # fmt: skip
        return 2
    if args.map:
        os.environ["VPR_MAP"] = str(args.map)  # worker processes read settings from env
    settings = Settings()
    from app.api.map_specs import MapsSettingError, map_specs

    try:
        map_specs(settings)
    except MapsSettingError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    level = args.log_level or settings.log_level
    os.environ["VPR_LOG_LEVEL"] = level
    workers = args.workers or settings.workers
    configure_logging(level)
    shared = None
    if workers > 1 and settings.session_dir is None:
        # robot sessions must reach the same state whichever worker gets a frame
        shared = tempfile.mkdtemp(prefix="vpr-sessions-")
        os.environ["VPR_SESSION_DIR"] = shared
    # With no map, each worker's loader builds the default map once (a lock file keeps two
    # builders apart) while /health answers and /ready says 503 until it is loaded.
    uvicorn.run(
        "app.api.serve:app_from_env",
        factory=True,
        host=args.host or settings.host,
        port=settings.port if args.port is None else args.port,
        workers=workers,
        log_level=level.lower(),
        access_log=False,  # our middleware writes one JSON line per request
        **uvicorn_options(),
    )
    if shared is not None:
        shutil.rmtree(shared, ignore_errors=True)
    return 0


def app_from_env() -> Any:
    """Factory uvicorn calls in each worker: settings from the environment."""
    from app.api.app import create_app

    settings = Settings()
    configure_logging(settings.log_level)
    return create_app(settings)
