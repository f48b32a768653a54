"""``python -m app scene render``: render the synthetic two-rounds church scene to a folder."""

from __future__ import annotations

import argparse
from pathlib import Path

from app.scene import PRESETS, render_scene
from app.scene.config import observations_note


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, required=True, help="output folder (empty or a scene)")
    parser.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        default="paper",
        help="paper: 364 + 114 photos at 640x480; small: 60 at 320x240",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of textures and jitter")
    parser.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    jitter = parser.add_argument_group(
        "photometric jitter", "half-ranges of the per-photo draws around 1; 0 turns one off"
    )
    jitter.add_argument(
        "--exposure-jitter", type=float, default=None, metavar="E",
        help="gain 1 +- E (default: the preset's, 0.15)",
    )  # fmt: skip
    jitter.add_argument(
        "--gamma-jitter", type=float, default=None, metavar="G",
        help="tone curve exponent 1 +- G (default: the preset's, 0.08)",
    )  # fmt: skip
    jitter.add_argument(
        "--white-balance-jitter", type=float, default=None, metavar="W",
        help="per-channel gain 1 +- W (default: the preset's, 0.03)",
    )  # fmt: skip
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def main(args: argparse.Namespace) -> int:
    chosen = {
        "exposure": args.exposure_jitter,
        "gamma": args.gamma_jitter,
        "white_balance": args.white_balance_jitter,
    }
    photometric = {k: v for k, v in chosen.items() if v is not None}
    try:
        s = render_scene(
            args.out,
            args.preset,
            args.seed,
            progress=not args.quiet,
            workers=args.workers,
            photometric=photometric or None,
        )
    except (ValueError, OSError) as exc:
        print(f"error: {exc}")
        return 2
    note = observations_note(s.n_truncated, PRESETS[args.preset].max_observations)
    print(
        f"{s.n_images} photos, {s.n_points} 3D points, {s.n_observations} observations "
        f"({note}) in {s.seconds:.1f} s -> {s.out}"
    )
    print(f"contact sheet: {s.contact_sheet}")
    return 0
