"""`python -m app openapi [--out openapi/openapi.json] [--check]`: write or check the spec."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

DEFAULT_OUT = Path(__file__).resolve().parents[2] / "openapi" / "openapi.json"


def spec() -> dict[str, Any]:
    """The app's OpenAPI document (no map is loaded to produce it)."""
    from app.api.app import create_app
    from app.settings import Settings

    return create_app(Settings()).openapi()


def render(doc: dict[str, Any]) -> str:
    return json.dumps(doc, indent=2, sort_keys=True) + "\n"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="where to write the spec")
    parser.add_argument(
        "--check", action="store_true", help="exit 1 if the file differs from the app's spec"
    )


def main(args: argparse.Namespace) -> int:
    text = render(spec())
    out: Path = args.out
    if args.check:
        current = out.read_text() if out.is_file() else ""
        if current != text:
            print(f"{out} is out of date; run `python -m app openapi`", file=sys.stderr)
            return 1
        print(f"{out} is up to date")
        return 0
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(f"wrote {out}")
    return 0
