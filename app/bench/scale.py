"""`python -m app bench scale`: maps of N references, the walk among distractors, side by side
with the walk's own map.

The map of ``--walk`` (a folder with poses.csv, e.g. GardensPoint's day_left frames) is built
alone, and again inside maps of each ``--sizes`` N: the walk, then distractor views of the
photos under ``--distractors`` (``app.bench.scale_photos``: other places, real and synthetic,
with thumbnails among them), then, past what those give, perturbed copies of their features
(``app.bench.scale_replicas``; how many is printed). Every map is built as ``map build``
builds it (``--index auto``: a two-stage map past 1M descriptors), at ``--working-width``.
Printed per map: references, descriptors, build seconds (extraction at the measured photos
per second, writing, calibration), disk, the first stage's recall@20 of the right place
(in process), then over HTTP, each map served by its own server started on a cold page
cache and queried with ``--queries`` alternately with the walk's map: seconds to /ready,
the first answer, p50, R@1, precision, the server's RSS.
"""

from __future__ import annotations

import argparse
import dataclasses
import pickle
import time
from pathlib import Path
from typing import Any

import numpy as np

from app.bench.harness import add_json_argument, write_figures

RECALL_AT = 20


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--walk", type=Path, required=True, help="the walk: folder + poses.csv")
    parser.add_argument("--queries", type=Path, required=True, help="its queries: the same")
    parser.add_argument("--distractors", type=Path, nargs="+", required=True,
                        help="folders of photos of other places")  # fmt: skip
    parser.add_argument("--sizes", default="1000,5160", help="references per map (comma list)")
    parser.add_argument("--out", type=Path, required=True, help="work folder (maps, caches)")
    parser.add_argument("--working-width", type=int, default=640, help="pixels (default 640)")
    parser.add_argument("--tolerance", type=float, default=2.0, help="map units (default 2)")
    parser.add_argument("--workers", type=int, default=None, help="extraction processes")
    parser.add_argument("--max-real", type=int, default=5060,
                        help="distractor views extracted at most; past them, copies")  # fmt: skip
    parser.add_argument("--no-http", action="store_true", help="in-process figures only")
    add_json_argument(parser)


def _features(paths: list[Path], config: Any, workers: int | None, cache: Path) -> tuple:
    """(features of every path, seconds per photo), extracted once and kept in ``cache``."""
    from app.describe.pool import extract_all

    if cache.is_file():
        with open(cache, "rb") as f:
            return pickle.load(f)
    t0 = time.perf_counter()
    feats = extract_all(paths, config, workers, bar=True)
    got = (feats, (time.perf_counter() - t0) / max(len(paths), 1))
    with open(cache, "wb") as f:
        pickle.dump(got, f, protocol=pickle.HIGHEST_PROTOCOL)
    return got


def _disk_bytes(map_dir: Path) -> int:
    """Bytes of the map's own files (its photos, hard links to the sources, aside)."""
    return sum(p.stat().st_size for p in map_dir.rglob("*")
               if p.is_file() and "images" not in p.relative_to(map_dir).parts)  # fmt: skip


def first_stage_recall(ref_map: Any, queries: list[Any], truth: np.ndarray, tol: float) -> float:
    """Share of queries whose right place (a reference within ``tol`` of the truth x) is among
    the first stage's ``RECALL_AT`` references (NaN on a map without a first stage)."""
    stage = ref_map.first_stage
    if stage is None:
        return float("nan")
    x = np.asarray(ref_map.positions)[:, 0]
    hits = []
    for q, t in zip(queries, truth, strict=True):
        _, rows = stage.search(stage.encode(q.descriptors[:1000], q.hog), RECALL_AT)
        hits.append(bool(np.any(np.abs(x[rows[rows >= 0]] - t) <= tol)))
    return float(np.mean(hits))


def _build(name: str, source: Any, feats: Any, out: Path, config: Any, per_photo: float,
           real: int) -> tuple[Any, dict[str, Any]]:  # fmt: skip
    from app.localize.calibration import calibrate_map
    from app.maps.build import build_map
    from app.maps.writer import MapWriter

    kind = "two-stage" if len(source.images) >= 20_000 else "auto"  # streamed past 20k photos
    t0 = time.perf_counter()
    snap = build_map(source, out / name, config, index_kind=kind, overwrite=True, features=feats)
    t1 = time.perf_counter()
    writer = MapWriter(out / name)
    calibrate_map(writer)
    t2 = time.perf_counter()
    snap = writer.snapshot
    fig = {
        "references": len(snap.image_ids),
        "replicated": len(snap.image_ids) - real,
        "descriptors": int(snap.n_descriptors),
        "search": snap.info()["search"],
        "extract_s": round(per_photo * real, 1),
        "write_s": round(t1 - t0, 1),
        "calibrate_s": round(t2 - t1, 1),
        "disk_mb": round(_disk_bytes(out / name) / 2**20, 1),
    }
    fig["build_s"] = round(fig["extract_s"] + fig["write_s"] + fig["calibrate_s"], 1)
    if snap.first_stage is not None:
        fig["first_stage"] = snap.info()["first_stage"]
    return snap, fig


def main(args: argparse.Namespace) -> int:
    from app.bench.scale_photos import write_distractors
    from app.bench.scale_replicas import Joined, Replicas
    from app.bench.scale_serve import serve_side_by_side
    from app.describe.config import preset_config
    from app.describe.extract import describe_file
    from app.maps.importers import load_source
    from app.maps.model import MapSource, SourceImage

    args.out.mkdir(parents=True, exist_ok=True)
    config = dataclasses.replace(preset_config("robust"), working_width=args.working_width)
    sizes = [int(s) for s in str(args.sizes).split(",") if s.strip()]
    walk, queries = load_source(args.walk), load_source(args.queries)
    want = min(max(sizes) - len(walk.images), args.max_real)
    views = write_distractors(args.distractors, args.out / "distractors", want)
    wf, walk_rate = _features([im.path for im in walk.images], config, args.workers,
                              args.out / "walk.features")  # fmt: skip
    df, rate = _features([im.path for im in views.images], config, args.workers,
                         args.out / "distractors.features")  # fmt: skip
    truth = np.array([im.position[0] for im in queries.images], np.float64)
    figures: dict[str, Any] = {"photos_per_s_extracting": round(1.0 / max(rate, 1e-9), 2)}
    print(f"distractor views: {len(views.images)}; extraction {1 / rate:.2f} photos/s")
    _, small = _build("walk", walk, wf, args.out, config, walk_rate, len(walk.images))
    figures["walk"] = small
    print("walk", small)
    frames = [Path(im.path).read_bytes() for im in queries.images]  # the photos as taken
    for n in sizes:
        real = min(len(views.images), n - len(walk.images))
        extra = n - len(walk.images) - real
        imgs = list(walk.images) + list(views.images[:real])
        for i in range(extra):  # each copy stands at a place of its own, its photo its source's
            src = views.images[i % real]
            x = 10_000.0 + real + i
            imgs.append(SourceImage(f"r{i:07d}_{src.name}", src.path, np.array([x, 0.0, 0.0]),
                                    label="replica"))  # fmt: skip
        feats = Joined(wf, df[:real], Replicas(df[:real], extra, seed=n))
        source = MapSource(images=tuple(imgs), name=f"scale-{n}")
        snap, fig = _build(f"scale-{n}", source, feats, args.out, config, rate,
                           len(walk.images) + real)  # fmt: skip
        qf = [describe_file(im.path, snap.extract_config) for im in queries.images]
        fig["first_stage_recall_at_20"] = round(first_stage_recall(snap, qf, truth,
                                                                   args.tolerance), 3)  # fmt: skip
        if not args.no_http:
            served = serve_side_by_side({"walk": args.out / "walk", "map": args.out / f"scale-{n}"},
                                        frames, truth, args.tolerance)  # fmt: skip
            fig["http"] = served["map"]
            fig["walk_http"] = served["walk"]
            fig["p50_ratio"] = round(served["map"]["http_p50_ms"]
                                     / served["walk"]["http_p50_ms"], 2)  # fmt: skip
        figures[str(n)] = fig
        print(n, fig, flush=True)
    write_figures(args.json, figures)
    return 0
