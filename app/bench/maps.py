"""``python -m app bench map``: render, build, add, load figures and ANN recall on real data.

Prints one line per figure and a JSON summary. Timings on a shared machine are noisy: each
repeated figure is the median of ``--repeat`` runs, and ANN speed is a ratio to exact search
measured in the same run on the same queries. ``--photos N`` builds the map from N of the
scene's photos (evenly spread along its route) for a quick run.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import shutil
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

from app.bench.harness import add_json_argument, median_s, write_figures


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--scene",
        type=Path,
        default=Path("/tmp/paper-scene"),
        help="scene folder (rendered there first when missing)",
    )
    p.add_argument("--preset", default="paper", help="scene preset when rendering")
    p.add_argument("--out", type=Path, default=Path("/tmp/paper-map"), help="map to build")
    p.add_argument("--workers", type=int, default=None, help="processes (default: cores)")
    p.add_argument("--repeat", type=int, default=3, help="runs per repeated figure")
    p.add_argument("--reuse", action="store_true", help="reuse an existing map at --out")
    p.add_argument(
        "--add-round",
        type=int,
        default=0,
        metavar="N",
        help="also add N photos one by one as a second round (as POST /admin/references "
        "does) and time the adds and the k-NN search before and after",
    )
    p.add_argument(
        "--photos",
        type=int,
        default=None,
        metavar="N",
        help="build from N of the scene's photos, evenly spread (default: all)",
    )
    add_json_argument(p)


def some_photos(source: Any, n: int | None) -> Any:
    """The ``MapSource`` with ``n`` of its photos, evenly spread (all when None or more),
    and the sightings of its 3D points by those photos only."""
    if n is None or n >= len(source.images):
        return source
    if n < 2:
        raise SystemExit(f"--photos must be at least 2, got {n}")
    keep = np.unique(np.linspace(0, len(source.images) - 1, n).astype(np.int64))
    images = tuple(source.images[i] for i in keep)
    if source.obs_image is None:
        return dataclasses.replace(source, images=images)
    new_index = np.full(len(source.images), -1, np.int64)
    new_index[keep] = np.arange(keep.size)
    seen = new_index[source.obs_image] >= 0
    return dataclasses.replace(
        source,
        images=images,
        obs_point=source.obs_point[seen],
        obs_image=new_index[source.obs_image[seen]],
        obs_xy=source.obs_xy[seen],
    )


def _du(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def ann_figures(m: Any, repeat: int, n_query_images: int = 3) -> dict[str, Any]:
    """recall@2 and speed of approximate indexes vs exact search on the map's descriptors.

    Queries are real photos' descriptors; each photo's own rows are held out (exact: not in
    the index; approximate: filtered by id), so neighbours come from the other photos, as for
    a new photo of the same place. The map's own index is swept over its search parameter;
    the other approximate kind is built for comparison, and HNSW over fp16 and 8-bit vectors.
    """
    from app.maps import index as fx

    rng = np.random.default_rng(0)
    qids = rng.choice(m.image_ids, n_query_images, replace=False)
    desc = np.ascontiguousarray(m.descriptors, np.float32)
    held = np.isin(m.desc_image, qids)
    keep = np.nonzero(~held)[0]
    exact = fx.build_index(desc[keep], keep, fx.IndexSpec("flat"))
    queries = [m.image_features(int(i)).descriptors for i in qids]
    skip = np.nonzero(held)[0]
    out: dict[str, Any] = {
        "query_images": qids.tolist(),
        "k": 2,
        "query_descriptors": int(np.mean([len(q) for q in queries])),
    }
    t_exact = sum(median_s(lambda q=q: fx.search(exact, q, 2), repeat) for q in queries)
    truth = [fx.search(exact, q, 2)[1] for q in queries]
    out["exact_ms_per_photo"] = 1000 * t_exact / len(queries)
    own = m._base.index if m.index_spec.kind != "flat" else None
    for kind in ("hnsw", "ivf"):
        if own is not None and m.index_spec.kind == kind:
            index = own
        else:
            t0 = time.perf_counter()
            index = fx.build_index(desc, np.arange(len(desc)), fx.choose_spec(len(desc), kind))
            out[f"{kind}_build_s"] = time.perf_counter() - t0
        sweep = []
        for value in (8, 16, 32, 64) if kind == "hnsw" else (1, 4, 8, 16):
            if kind == "hnsw":
                old, index.hnsw.efSearch = index.hnsw.efSearch, value
            else:
                old, index.nprobe = index.nprobe, value
            got = [fx.search(index, q, 2, skip)[1] for q in queries]
            rec = float(np.mean([fx.recall_at_k(g, t) for g, t in zip(got, truth, strict=True)]))
            t = sum(
                median_s(lambda q=q, ix=index: fx.search(ix, q, 2, skip), repeat) for q in queries
            )
            sweep.append(
                {
                    "param": value,
                    "recall_at_2": round(rec, 4),
                    "ms_per_photo": 1000 * t / len(queries),
                    "speedup": t_exact / t,
                }
            )
            if kind == "hnsw":
                index.hnsw.efSearch = old
            else:
                index.nprobe = old
        out[kind] = sweep
    out["hnsw_storage"] = _quantized_hnsw(desc, queries, truth, skip, t_exact, repeat)
    return out


def _quantized_hnsw(
    desc: np.ndarray,
    queries: list[np.ndarray],
    truth: list[np.ndarray],
    skip: np.ndarray,
    t_exact: float,
    repeat: int,
) -> list[dict[str, Any]]:
    """HNSW (M 16) over float32 vectors against fp16 and 8-bit ones: what the index weighs,
    its recall@2 and speed at efSearch 8 and 16 (the map keeps float32: see the rows)."""
    import faiss

    from app.maps import index as fx

    rows = []
    sample = desc[np.random.default_rng(1).choice(len(desc), min(len(desc), 100_000), False)]
    for name, qtype in (("float32", None), ("fp16", "QT_fp16"), ("8-bit", "QT_8bit")):
        index: Any = (
            faiss.IndexHNSWFlat(desc.shape[1], fx.HNSW_M)
            if qtype is None
            else faiss.IndexHNSWSQ(desc.shape[1], getattr(faiss.ScalarQuantizer, qtype), fx.HNSW_M)
        )
        index.hnsw.efConstruction = fx.HNSW_EF_CONSTRUCTION
        index.train(sample)
        index.add(desc)
        mib = len(faiss.serialize_index(index)) / 2**20
        for ef in (8, 16):
            index.hnsw.efSearch = ef
            got = [fx.search(index, q, 2, skip)[1] for q in queries]
            rec = float(np.mean([fx.recall_at_k(g, t) for g, t in zip(got, truth, strict=True)]))
            t = sum(
                median_s(lambda q=q, ix=index: fx.search(ix, q, 2, skip), repeat) for q in queries
            )
            rows.append({"vectors": name, "index_mib": round(mib, 1), "ef_search": ef,
                         "recall_at_2": round(rec, 4), "ms_per_photo": 1000 * t / len(queries),
                         "speedup": t_exact / t})  # fmt: skip
    return rows


def main(args: argparse.Namespace) -> int:
    from app.describe.config import ExtractConfig
    from app.describe.extract import describe_file
    from app.maps.build import build_map
    from app.maps.importers import load_source
    from app.maps.store import open_map
    from app.maps.writer import MapWriter

    fig: dict[str, Any] = {}
    if not (args.scene / "scene.json").is_file():
        from app.scene import render_scene

        t0 = time.perf_counter()
        render_scene(args.scene, args.preset, 0, progress=True, workers=args.workers)
        fig["render_s"] = time.perf_counter() - t0
        print(f"render {args.preset}: {fig['render_s']:.1f} s")
    if not (args.reuse and (args.out / "manifest.json").is_file()):
        source = some_photos(load_source(args.scene), args.photos)
        t0 = time.perf_counter()
        build_map(source, args.out, ExtractConfig(), args.workers, bar=True, overwrite=True)
        fig["build_s"] = time.perf_counter() - t0
        print(f"build: {fig['build_s']:.1f} s")
    fig["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    fig["size_on_disk_mb"] = _du(args.out) / 2**20
    fig["photos_mb"] = _du(args.out / "images") / 2**20
    fig["load_s"] = median_s(lambda: open_map(args.out), args.repeat)
    m = open_map(args.out)
    fig["images"], fig["descriptors"] = len(m.image_ids), len(m.descriptors)
    print(
        f"map: {fig['images']} images, {fig['descriptors']} descriptors, "
        f"{fig['size_on_disk_mb']:.0f} MB on disk ({fig['photos_mb']:.0f} MB photos), "
        f"peak RSS {fig['peak_rss_mb']:.0f} MB; load {fig['load_s']:.2f} s"
    )
    q = m.image_features(int(m.image_ids[1])).descriptors
    fig["search_ms"] = 1000 * median_s(lambda: m.search(q, 2), max(args.repeat, 5))
    print(f"search {len(q)} descriptors, k=2: {fig['search_ms']:.1f} ms")
    # add: on a copy, so the benchmark map stays as built
    work = args.out.parent / f"{args.out.name}-addbench"
    shutil.rmtree(work, ignore_errors=True)
    shutil.copytree(args.out, work)
    photos = sorted((args.scene / "images").iterdir())[: max(args.repeat, 3)]
    writer = MapWriter(work)
    fig["extract_one_ms"] = 1000 * statistics.median(
        median_s(lambda p=p: describe_file(p, m.extract_config), 1) for p in photos
    )
    adds = []
    for n, p in enumerate(photos):
        t0 = time.perf_counter()
        writer.add(p, (0.0, 0.0, float(n)), name=f"bench-{n}.png")
        adds.append(time.perf_counter() - t0)
    fig["add_ms"] = 1000 * statistics.median(adds)
    print(f"add one image: {fig['add_ms']:.0f} ms (of which SURF {fig['extract_one_ms']:.0f} ms)")
    fig["load_after_adds_s"] = median_s(lambda: open_map(work), args.repeat)
    shutil.rmtree(work, ignore_errors=True)
    if args.add_round > 0:
        from app.bench.map_round import added_round, print_round

        fig["added_round"] = added_round(args.out, args.scene, args.add_round, args.repeat)
        print_round(fig["added_round"])
    fig["ann"] = ann_figures(m, args.repeat)
    a = fig["ann"]
    print(
        f"exact search: {a['exact_ms_per_photo']:.0f} ms per photo "
        f"({a['query_descriptors']} descriptors, k=2)"
    )
    for kind, param in (("hnsw", "efSearch"), ("ivf", "nprobe")):
        for row in a[kind]:
            print(
                f"  {kind} {param} {row['param']:>2}: recall@2 {row['recall_at_2']:.3f}, "
                f"{row['ms_per_photo']:.1f} ms, x{row['speedup']:.1f} vs exact"
            )
    for row in a["hnsw_storage"]:
        print(
            f"  hnsw {row['vectors']:>7} vectors ({row['index_mib']:.0f} MiB) efSearch "
            f"{row['ef_search']:>2}: recall@2 {row['recall_at_2']:.3f}, {row['ms_per_photo']:.1f} "
            f"ms, x{row['speedup']:.1f} vs exact"
        )
    print(json.dumps(fig, indent=1, default=float))
    write_figures(args.json, fig)
    return 0
