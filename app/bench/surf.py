"""``python -m app bench surf``: time our SURF and compare with OpenCV's reference figures.

Prints per image: size, keypoints, median and min wall milliseconds of
``detect_and_describe`` over the timed runs (after warm-up), the median process CPU time
(all threads; on a busy machine it shows the work done when wall time is inflated by other
processes), OpenCV's median from ``opencv_figures.json`` at the same threshold and thread
count, and the ratio of our wall median to it (below 1.0 is faster). OpenCV's figures were
measured on the same kind of 2-core machine; treat the ratio as a guide. The reference data
is the copy vendored with the tests (``tests/data/surf-reference``), so a fresh clone runs
it as it is; ``--reference`` points at another copy.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from app.bench.harness import add_json_argument, write_figures
from app.features import SurfConfig, detect_and_describe
from app.features._jit import get_threads, max_threads, set_threads

REFERENCE = Path(__file__).resolve().parents[2] / "tests" / "data" / "surf-reference"
DEFAULT_IMAGES = ("graf1_640x480", "leuvenA_640x480", "aero1_640x480", "basketball1_640x480")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--image",
        action="append",
        type=Path,
        metavar="PATH",
        help="image to time (repeatable); default: the 640x480 reference images",
    )
    parser.add_argument("--threshold", type=float, default=400.0, help="hessian threshold")
    parser.add_argument("--threads", type=int, default=1, help="threads (numba and OpenCV)")
    parser.add_argument("--repeat", type=int, default=10, help="timed runs per image (>= 10)")
    parser.add_argument("--warmup", type=int, default=2, help="untimed runs before timing")
    parser.add_argument(
        "--reference", type=Path, default=REFERENCE, help="folder of OpenCV's reference data"
    )
    parser.add_argument(
        "--invariance",
        action="store_true",
        help="also run the full rotation/scale invariance protocol (slow, hessian 100)",
    )
    add_json_argument(parser)


def _opencv_ms(reference: Path, image: str, threshold: float, threads: int) -> float | None:
    """OpenCV's detect-and-compute median for this image, threshold and thread count."""
    path = reference / "opencv_figures.json"
    if threads not in (1, 2) or not path.is_file():
        return None
    key = (
        "detect_and_compute_ms_1thread_median"
        if threads == 1
        else ("detect_and_compute_ms_2threads_median")
    )
    for row in json.loads(path.read_text())["timings"]:
        if row["image"] == image and row["hessian_threshold"] == threshold:
            return float(row[key])
    return None


def _time(
    gray: np.ndarray, config: SurfConfig, repeat: int, warmup: int
) -> tuple[list[float], list[float], int]:
    """Wall and process-CPU milliseconds of each timed run, and the keypoint count."""
    for _ in range(warmup):
        detect_and_describe(gray, config)
    wall, cpu, n = [], [], 0
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        n = len(detect_and_describe(gray, config))
        wall.append((time.perf_counter() - t0) * 1000.0)
        cpu.append((time.process_time() - c0) * 1000.0)
    return wall, cpu, n


def main(args: argparse.Namespace) -> int:
    if args.repeat < 10:
        print("--repeat must be at least 10", file=sys.stderr)
        return 2
    if not 1 <= args.threads <= max_threads():
        print(
            f"--threads must be in 1..{max_threads()} (raise NUMBA_NUM_THREADS for more)",
            file=sys.stderr,
        )
        return 2
    # Threads that spin at OpenMP barriers steal the core from the thread still working when
    # the machine is shared; sleeping instead costs microseconds per kernel launch when idle.
    # Read by the OpenMP runtime when the first parallel kernel starts, so set it here.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    before = (get_threads(), cv2.getNumThreads())
    set_threads(args.threads)
    cv2.setNumThreads(args.threads)
    try:
        return _run(args)
    finally:
        set_threads(before[0])
        cv2.setNumThreads(before[1])


def _run(args: argparse.Namespace) -> int:
    config = SurfConfig(hessian_threshold=args.threshold)
    paths = args.image or [args.reference / "images" / f"{n}.png" for n in DEFAULT_IMAGES]
    if not args.image and not all(p.is_file() for p in paths):
        print(
            f"{args.reference}: no reference images there; pass --reference DIR (the folder "
            "of tests/data/surf-reference) or --image PATH",
            file=sys.stderr,
        )
        return 2

    t0 = time.perf_counter()
    detect_and_describe(np.full((64, 64), 128, np.uint8), config)
    first = (time.perf_counter() - t0) * 1000.0
    print(f"first call (compile or load kernels from cache): {first:.0f} ms")
    figures: dict = {
        "threshold": args.threshold,
        "threads": args.threads,
        "runs": args.repeat,
        "first_call_ms": first,
        "images": [],
    }
    print(
        f"threshold {args.threshold:g}, threads {args.threads}, runs {args.repeat}, "
        f"OMP_WAIT_POLICY={os.environ['OMP_WAIT_POLICY']}"
    )
    header = (
        f"{'image':<28}{'size':>10}{'kpts':>7}{'median':>9}{'min':>9}{'cpu':>9}"
        f"{'opencv':>9}{'ratio':>7}"
    )
    print(header)
    for path in paths:
        gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if gray is None:
            print(f"cannot read image {path}", file=sys.stderr)
            return 1
        times, cpu, n = _time(gray, config, args.repeat, args.warmup)
        med = statistics.median(times)
        ref = _opencv_ms(args.reference, path.name, args.threshold, args.threads)
        ref_s = f"{ref:9.1f}" if ref else f"{'-':>9}"
        ratio = f"{med / ref:7.2f}" if ref else f"{'-':>7}"
        size = f"{gray.shape[1]}x{gray.shape[0]}"
        print(
            f"{path.name:<28}{size:>10}{n:>7}{med:9.1f}{min(times):9.1f}"
            f"{statistics.median(cpu):9.1f}{ref_s}{ratio}"
        )
        figures["images"].append(
            {
                "image": path.name,
                "width": gray.shape[1],
                "height": gray.shape[0],
                "keypoints": n,
                "median_ms": med,
                "min_ms": min(times),
                "cpu_ms": statistics.median(cpu),
                "opencv_ms": ref,
                "ratio": med / ref if ref else None,
            }
        )
    write_figures(args.json, figures)
    if args.invariance:
        from app.bench.invariance import print_protocol

        print_protocol(args.reference)
    return 0
