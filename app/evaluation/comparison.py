"""The seed paper's comparison of SURF, ICP-BP and EMD on a map (Yasin et al., Section 4).

Scores every query against every reference with each backend, then writes the tables, figures
and reports; the protocol and the files' columns are documented in ``app.evaluation.analysis``.
ICP-BP runs once per salient-point method: ``icp_bp`` is the service's (the thinning), and
each of ``icp_variants`` (default: the paper's Algorithm 1) is a run of its own, named
``icp_bp_<variant>``. Then each backend's refusals are counted on the queries and on photos of
places the map does not cover (``app.evaluation.refusal``).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from app.backends.base import Backend, get_backend
from app.backends.icp_bp import SALIENT_METHODS, IcpBpBackend, IcpBpConfig, salient_mask
from app.backends.refusal import read_limits
from app.errors import InvalidSource
from app.evaluation import photometric, refusal
from app.evaluation.analysis import (
    BackendRun,
    Photos,
    analyse,
    default_radii,
    split_photos,
    summarise,
)
from app.evaluation.figures import NO_FIGURES, can_draw, choose_query, write_figures
from app.evaluation.figures_extra import write_extra_figures
from app.evaluation.paper import paper_of
from app.evaluation.report import write_report_md
from app.evaluation.tables import version_excerpt, write_refusal_csv, write_tables
from app.localize import selected_average
from app.maps.model import MapSource, ReferenceMap

EXCERPT_ROWS = 10  # queries of each run shown in report.md's Tables 2-5


def _read_gray(path: Path) -> np.ndarray:
    import cv2

    gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if gray is None:
        raise InvalidSource(f"cannot read query photo {path}; is it an image file?")
    return gray


def score_backend(
    name: str,
    ref_map: ReferenceMap,
    queries: Photos,
    refs: Photos,
    step: Callable[[], None] | None = None,
    backend: Backend | None = None,
) -> BackendRun:
    """Prepare backend ``name`` (or the given ``backend``, run as ``name``) on the references
    and time it on every query."""
    backend = backend if backend is not None else get_backend(name)
    t0 = time.perf_counter()
    scorer = backend.prepare(ref_map, refs.ids)
    prepare_s = time.perf_counter() - t0
    if not np.array_equal(np.asarray(scorer.reference_ids), refs.ids):
        order = {int(i): c for c, i in enumerate(scorer.reference_ids)}
        cols = np.array([order[int(i)] for i in refs.ids])
    else:
        cols = None
    scores = np.zeros((len(queries), len(refs)), dtype=np.float64)
    query_ms = np.zeros(len(queries), dtype=np.float64)
    for i in range(len(queries)):
        gray = _read_gray(queries.paths[i]) if queries.paths else None
        t = time.perf_counter()
        if gray is None:
            row = scorer.score_map_image(int(queries.ids[i]))
        else:
            row = scorer.score_image(gray)
        query_ms[i] = (time.perf_counter() - t) * 1e3
        scores[i] = row if cols is None else np.asarray(row)[cols]
        if step is not None:
            step()
    return BackendRun(name, bool(scorer.higher_is_better), scores, query_ms, prepare_s)


def check_backends(
    ref_map: ReferenceMap, backends: Sequence[str], icp_variants: Sequence[str] = ()
) -> None:
    """Fail fast, before a long run: ValueError for an unknown name (or none, or an unknown
    ICP-BP variant), BackendNotImplemented / BackendUnavailable when a backend cannot run on
    this map."""
    if not backends:
        raise ValueError("name at least one backend (surf, icp_bp, emd)")
    bad = [v for v in icp_variants if v not in SALIENT_METHODS or v == "thinning"]
    if bad:
        raise ValueError(f"unknown ICP-BP variants {bad}; valid variants: algorithm1")
    for name in backends:
        get_backend(name)
        if name == "icp_bp":
            from app.backends.icp_bp import require_points

            require_points(ref_map)


def served_name(run_name: str) -> str:
    """The registered backend a run is a variant of (``icp_bp_algorithm1`` -> ``icp_bp``)."""
    return "icp_bp" if run_name.startswith("icp_bp") else run_name


def plan_runs(
    backends: Sequence[str],
    icp_variants: Sequence[str],
    icp_options: Mapping[str, Any] | None = None,
) -> list[tuple[str, Backend]]:
    """(run name, backend) of every run: each backend, and after icp_bp its variants;
    ``icp_options`` (IcpBpConfig fields, e.g. max_points, tau) apply to every ICP-BP run."""
    options = dict(icp_options or {})
    runs: list[tuple[str, Backend]] = []
    for name in backends:
        if name != "icp_bp":
            runs.append((name, get_backend(name)))
            continue
        runs.append((name, IcpBpBackend(IcpBpConfig(**options)) if options else get_backend(name)))
        for variant in icp_variants:
            config = IcpBpConfig(**{**options, "salient": variant})
            runs.append((f"icp_bp_{variant}", IcpBpBackend(config)))
    return runs


def run_comparison(
    ref_map: ReferenceMap,
    backends: list[str],
    out_dir: Path,
    progress: Callable[[float], None] | None = None,
    queries: MapSource | Sequence[int] | np.ndarray | None = None,
    radii: Sequence[float] | None = None,
    figure_query: int | None = None,
    icp_variants: Sequence[str] = ("algorithm1",),
    icp_options: Mapping[str, Any] | None = None,
    outside: Path | None = None,
    refusals: bool = True,
    versus: Path | None = None,
    labels: tuple[str, str] = ("this map", "other map"),
) -> dict[str, Any]:
    """Run the comparison, write every file into ``out_dir`` and return report.json's dict.

    progress: called with the fraction done in [0, 1]. figure_query: index (in query order) of
    the query of Figures 14-16 (default: the paper's image 101 when it is a query, else the
    middle one). icp_variants: extra ICP-BP runs by salient method; icp_options: IcpBpConfig
    fields for every ICP-BP run (the refusal counts use the service's). outside: a folder of photos
    of places the map does not cover (beside the flat grey and noise frames made here);
    refusals: False skips the refusal counts. versus: an earlier comparison's folder set beside
    this one (``app.evaluation.photometric``), labels: (this, that). Raises ValueError for an
    unknown backend, BackendUnavailable when a backend cannot run on this map.
    """
    check_backends(ref_map, backends, icp_variants)
    plan = plan_runs(backends, icp_variants, icp_options)  # ValueError for bad ICP-BP options
    other = photometric.read_report(versus) if versus is not None else None
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    q, refs = split_photos(ref_map, queries)
    radii = list(radii) if radii is not None else default_radii(q, refs)
    photos = refusal.outside_photos(ref_map, outside) if refusals else {}
    total = len(plan) * len(q) + (len(q) + len(photos)) * len(backends) * refusals + 1
    done = 0

    def step() -> None:
        nonlocal done
        done += 1
        if progress is not None:
            progress(min(done / total, 1.0))

    runs = [score_backend(name, ref_map, q, refs, step, backend) for name, backend in plan]
    analyses = [analyse(run, q, refs) for run in runs]
    report: dict[str, Any] = {
        "map": ref_map.name,
        "map_path": _map_path(ref_map),
        "source_photometric": photometric.source_photometric(ref_map),
        "protocol": "given queries" if queries is not None else "odd queries, even references",
        "n_queries": len(q),
        "n_references": len(refs),
        "n_excluded_unsequenced": len(ref_map.image_ids) - len(q) - len(refs)
        if not isinstance(queries, MapSource)
        else 0,
        "radii": radii,
        "runs": [r.name for r in runs],
        "icp_bp_config": {n: _config_of(b) for n, b in plan if isinstance(b, IcpBpBackend)},
        "backends": {r.name: summarise(r, a, radii) for r, a in zip(runs, analyses, strict=True)},
        "paper": {r.name: paper_of(r.name) for r in runs if paper_of(r.name)},
    }
    # Each backend's summary is also a top-level key, so report.json reads per backend both as
    # report["surf"]["n1"] and as report["backends"]["surf"]["n1"].
    report.update(report["backends"])
    if refusals:
        own = _own_verdicts(ref_map, plan, backends, q, refs, step)
        seen = refusal.outside_verdicts(ref_map, backends, photos, step)
        report["refusal"] = refusal.refusal_summary(seen, list(photos), own)
    chosen = choose_query(q, figure_query)
    shown = sorted({*range(min(EXCERPT_ROWS, len(q))), chosen})
    report["version_excerpts"] = {
        r.name: version_excerpt(a, q, refs, shown) for r, a in zip(runs, analyses, strict=True)
    }
    files = write_tables(out, runs, analyses, q, refs, report)
    if refusals:
        files.append(write_refusal_csv(out, report["refusal"]))
    selected = {r.name: selected_average(ref_map, served_name(r.name)) for r in runs}
    draw = can_draw()  # without matplotlib: every file but the PNGs, and a note saying so
    records = write_figures(out, runs, q, refs, chosen) if draw else []
    salient = _salient(ref_map, plan)
    if salient is not None:
        report["icp_salient_points"] = {k: int(m.sum()) for k, m in salient[1].items()}
    if draw:
        records += write_extra_figures(out, runs, analyses, q, refs, selected, salient)
    else:
        report["figures_missing"] = NO_FIGURES
    if other is not None:
        report["versus"] = photometric.versus_summary(report, other, *labels)
        other_map = photometric.open_other(other)
        evidence = photometric.tone_and_view(ref_map, other_map) if other_map else None
        if evidence is not None:
            report["versus"]["tone_and_view"] = {
                k: v for k, v in evidence.items() if not isinstance(v, list)
            }
            if draw:
                records.append(photometric.photometric_figure(out, evidence, labels))
    report["selected_average"] = selected
    report["refusal_limits"] = {
        name: read_limits(ref_map.meta, name) for name in backends if name != "surf"
    }
    report["figure_query"] = {
        "index": chosen,
        "id": int(q.ids[chosen]),
        "seq": int(q.sequences[chosen]),
    }
    report["figures"] = [{k: v for k, v in r.items() if k != "data"} for r in records]
    figures_doc = {"figure_query": report["figure_query"], "figures": records}
    (out / "figures.json").write_text(json.dumps(figures_doc, indent=1) + "\n")
    files += [r["file"] for r in records] + ["figures.json"]
    report["files"] = sorted([*files, "report.md", "report.json"])
    write_report_md(out / "report.md", report)
    (out / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    step()
    return report


def _own_verdicts(
    ref_map: ReferenceMap,
    plan: list[tuple[str, Backend]],
    backends: Sequence[str],
    q: Photos,
    refs: Photos,
    step: Callable[[], None],
) -> dict[str, refusal.Verdicts]:
    """Refusals of the comparison's own queries by every backend the service serves."""
    if q.paths:  # photos outside the map with known poses: as the service answers them
        photos = {p.name: _read_gray(p) for p in q.paths}
        return refusal.outside_verdicts(ref_map, backends, photos, step)
    by_name = dict(plan)
    return {
        name: refusal.query_verdicts(ref_map, by_name[name], q.ids, refs.ids, step)
        for name in backends
    }


def _salient(
    ref_map: ReferenceMap, plan: list[tuple[str, Backend]]
) -> tuple[np.ndarray, dict[str, np.ndarray]] | None:
    """(map points, salient mask per ICP-BP run) for the salient-point figure."""
    icp_runs = [(n, b) for n, b in plan if isinstance(b, IcpBpBackend)]
    if not icp_runs or ref_map.points3d is None:
        return None
    points = np.asarray(ref_map.points3d, dtype=np.float64)
    counts = np.zeros(len(points), dtype=np.int64)
    for i in ref_map.image_ids:
        np.add.at(counts, np.asarray(ref_map.observed_points(int(i)), np.int64), 1)
    masks = {n: salient_mask(points, counts, b.config) for n, b in icp_runs}
    return points, masks


def _config_of(backend: IcpBpBackend) -> dict[str, Any]:
    """An ICP-BP run's parameters as JSON (the ICP settings flattened with an icp_ prefix)."""
    config = asdict(backend.config)
    icp = config.pop("icp")
    return {**config, **{f"icp_{k}": v for k, v in icp.items()}}


def _map_path(ref_map: ReferenceMap) -> str:
    path = getattr(ref_map, "path", None)
    return str(Path(path).resolve()) if path else ""
