"""The extraction flags of ``map build`` and ``map rebuild``: preset, SURF settings, working
size and FAISS index kind, and the ``ExtractConfig`` they make."""

from __future__ import annotations

import argparse
from typing import Any


def add_extract_flags(p: argparse.ArgumentParser, defaults: bool) -> None:
    """``--preset``, the SURF and working-size flags, ``--index``, ``--workers``, ``--quiet``;
    ``defaults``: a new map (the preset's values) rather than a rebuild (the map's own)."""
    from app.describe.config import DEFAULT_PRESET, PRESETS

    of = "the preset's" if defaults else "the map's"
    p.add_argument(
        "--preset",
        choices=list(PRESETS),
        default=None,
        help="extraction preset (README.md, 'Presets'); default "
        + (f"{DEFAULT_PRESET}" if defaults else "the map's own settings")
        + "; the flags below override single values",
    )
    p.add_argument(
        "--workers", type=int, default=None, help="extraction processes (default: cores)"
    )
    p.add_argument("--hessian", type=float, default=None, help=f"SURF Hessian threshold ({of})")
    p.add_argument("--max-keypoints", type=int, default=None, help=f"strongest kept ({of})")
    p.add_argument("--extended", action="store_true", default=None, help="128-D descriptors")
    p.add_argument(
        "--upright",
        action=argparse.BooleanOptionalAction,
        default=None,
        help=f"upright SURF, no orientation ({of})",
    )
    p.add_argument(
        "--clahe", type=float, default=None, metavar="CLIP", help=f"CLAHE clip, 0 = off ({of})"
    )
    p.add_argument(
        "--working-width",
        default=None,
        metavar="PX|auto|native",
        help=f"width photos and queries are resized to before SURF ({of}; auto: chosen from "
        "the photos, native: each photo's own)",
    )
    p.add_argument(
        "--index",
        choices=["auto", "flat", "hnsw", "ivf", "two-stage"],
        default="auto",
        help="FAISS index: exact (flat), HNSW, IVF, two-stage (a whole-image code per "
        "photo searched first, the local features of its shortlist read from disk), or by "
        "size (auto: flat below 2k descriptors, HNSW below 1M, then two-stage)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def parse_working_width(value: str | None) -> object:
    """``--working-width``: pixels, AUTO_WIDTH, None (native), or ``...`` when not given."""
    from app.describe.config import AUTO_WIDTH

    if value is None:
        return ...  # not given: keep
    text = str(value).strip().lower()
    if text == "auto":
        return AUTO_WIDTH
    if text == "native":
        return None
    if not text.isdigit() or int(text) < 32:
        raise ValueError(f"--working-width must be auto, native or >= 32 pixels, got {value!r}")
    return int(text)


def extract_config(args: argparse.Namespace, base: Any) -> Any:
    """``base`` (an ExtractConfig), or the ``--preset``'s, with the flags given applied."""
    from dataclasses import replace

    from app.describe.config import preset_config

    if args.preset is not None:
        base = preset_config(args.preset)
    changes = {
        "hessian_threshold": args.hessian,
        "max_keypoints": args.max_keypoints,
        "extended": args.extended,
        "upright": args.upright,
        "clahe_clip": args.clahe,
    }
    out = replace(base, **{k: v for k, v in changes.items() if v is not None})
    width = parse_working_width(args.working_width)
    return out if width is ... else replace(out, working_width=width)
