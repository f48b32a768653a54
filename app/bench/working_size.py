"""`python -m app bench working-size`: what VPR_MAX_SIDE costs and keeps, per working size.

For each working size S (``--sides``), queries enlarged to ``--megapixels`` (a phone camera's
photo of the place, JPEG) are decoded at working size and localized as the service does, in
this process, one thread:
- cost: median milliseconds of decode, SURF and search, and the largest Python-traced memory
  (numpy arrays: the decoded image, SURF's responses) of one request;
- quality: on the map's paper protocol (odd-numbered photos as queries against the
  even-numbered ones, Yasin et al.), the share of queries whose best reference is a neighbour
  (|i - j| <= 2) and the median distance from the best reference to the query's camera.
The row ``sent`` localizes the map-size photos themselves (640x480 on the default map): the
quality a working size should keep.
"""

from __future__ import annotations

import argparse
import math
import time
import tracemalloc
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from app.api.uploads import decode_photo
from app.bench.harness import add_json_argument, bench_map, write_figures


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--map", type=Path, default=None, help="map dir (default: default map)")
    parser.add_argument("--sides", default="640,1024,1600,2048,3072", help="working sizes")
    parser.add_argument("--megapixels", type=float, default=25.0, help="size of the queries")
    parser.add_argument("--queries", type=int, default=40, help="odd photos used as queries")
    add_json_argument(parser)


def main(args: argparse.Namespace) -> int:
    import faiss

    from app.features._jit import get_threads, set_threads

    before = (get_threads(), faiss.omp_get_max_threads())
    set_threads(1)
    faiss.omp_set_num_threads(1)
    try:
        return _run(args)
    finally:
        set_threads(before[0])
        faiss.omp_set_num_threads(before[1])


def _run(args: argparse.Namespace) -> int:
    from app.backends.surf import SurfBackend
    from app.features import detect_and_describe
    from app.maps.store import open_map

    map_dir = bench_map(args.map)
    ref_map = open_map(map_dir)
    ids = np.asarray(ref_map.image_ids)
    seq = np.array([ref_map.image(int(i)).sequence for i in ids])
    odd, even = ids[seq % 2 == 1], ids[(seq % 2 == 0) & (seq > 0)]
    queries = odd[np.linspace(0, len(odd) - 1, min(args.queries, len(odd))).astype(int)]
    scorer = SurfBackend().prepare(ref_map, even)
    config = scorer.query_surf_config()
    ref_seq = np.array([ref_map.image(int(i)).sequence for i in scorer.reference_ids])
    ref_pos = np.array([ref_map.image(int(i)).position for i in scorer.reference_ids])
    width = int(math.sqrt(args.megapixels * 1e6 * 4 / 3))
    height = int(args.megapixels * 1e6 // width)
    sent, big = [], []
    for q in queries:
        img = cv2.imread(str(Path(map_dir) / "images" / ref_map.image(int(q)).name))
        if img is None:
            raise SystemExit(f"{map_dir}: photo of image {int(q)} unreadable")
        sent.append(cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes())
        large = cv2.resize(img, (width, height), interpolation=cv2.INTER_CUBIC)
        big.append(cv2.imencode(".jpg", large, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes())

    def run(photos: list[bytes], side: int | None) -> dict[str, Any]:
        hits, errors, ms, peaks = 0, [], [], []
        size = ""
        for q, data in zip(queries, photos, strict=True):
            tracemalloc.start()
            t0 = time.perf_counter()
            photo = decode_photo(data, 10**9, side)
            t1 = time.perf_counter()
            feats = detect_and_describe(photo.gray, config)
            t2 = time.perf_counter()
            scores = scorer.score_features(feats)
            t3 = time.perf_counter()
            peaks.append(tracemalloc.get_traced_memory()[1] / 2**20)
            tracemalloc.stop()
            best = int(np.argmax(scores))
            me = ref_map.image(int(q))
            hits += abs(int(ref_seq[best]) - me.sequence) <= 2
            errors.append(float(np.linalg.norm(ref_pos[best] - me.position)))
            ms.append(((t1 - t0) * 1e3, (t2 - t1) * 1e3, (t3 - t2) * 1e3))
            size = f"{photo.gray.shape[1]}x{photo.gray.shape[0]}"
        dec, surf, search = np.median(np.asarray(ms), axis=0).tolist()
        row = {
            "working": "sent" if side is None else side,
            "size": size,
            "decode_ms": dec,
            "surf_ms": surf,
            "search_ms": search,
            "peak_mib": max(peaks),
            "neighbour": hits / len(photos),
            "median_m": float(np.median(errors)),
        }
        print(
            f"{str(row['working']):8s}{size:>10s}  {dec:7.0f} {surf:7.0f} {search:7.0f}  "
            f"{max(peaks):8.0f}  {row['neighbour']:8.3f}  {row['median_m']:8.2f}"
        )
        return row

    print(f"map {map_dir}: {len(queries)} odd queries against {len(even)} even references; "
          f"queries enlarged to {width}x{height} JPEG; one thread")  # fmt: skip
    print("working     size  decode    SURF  search  peak MiB  neighbour  median m")
    rows = [run(sent, None)]
    rows += [run(big, side or None) for side in [int(s) for s in args.sides.split(",")]]
    write_figures(
        args.json,
        {
            "queries": len(queries),
            "references": len(even),
            "query_size": f"{width}x{height}",
            "rows": rows,
        },
    )
    return 0
