"""The seed paper's comparison of SURF, ICP-BP and EMD on a map (Yasin et al., Section 4).

Scores every query against every reference with each backend, then writes the tables, figures
and reports; the protocol and the files' columns are documented in ``app.evaluation.analysis``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from app.backends.base import get_backend
from app.errors import InvalidSource
from app.evaluation.analysis import (
    BackendRun,
    Photos,
    analyse,
    default_radii,
    split_photos,
    summarise,
)
from app.evaluation.figures import write_figures
from app.evaluation.paper import PAPER
from app.evaluation.report import write_report_md
from app.evaluation.tables import write_tables
from app.maps.model import MapSource, ReferenceMap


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
) -> BackendRun:
    """Prepare backend ``name`` on the references and time it on every query."""
    backend = get_backend(name)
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


def check_backends(ref_map: ReferenceMap, backends: Sequence[str]) -> None:
    """Fail fast, before a long run: ValueError for an unknown name (or none),
    BackendNotImplemented / BackendUnavailable when a backend cannot run on this map."""
    if not backends:
        raise ValueError("name at least one backend (surf, icp_bp, emd)")
    for name in backends:
        get_backend(name)
        if name == "icp_bp":
            from app.backends.icp_bp import require_points

            require_points(ref_map)


def run_comparison(
    ref_map: ReferenceMap,
    backends: list[str],
    out_dir: Path,
    progress: Callable[[float], None] | None = None,
    queries: MapSource | Sequence[int] | np.ndarray | None = None,
    radii: Sequence[float] | None = None,
    figure_query: int | None = None,
) -> dict[str, Any]:
    """Run the comparison, write every file into ``out_dir`` and return report.json's dict.

    progress: called with the fraction done in [0, 1]. figure_query: index (in query order) of
    the query of Figures 14-16 (default: the middle one). Raises ValueError for an unknown
    backend, BackendUnavailable when a backend cannot run on this map.
    """
    check_backends(ref_map, backends)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    q, refs = split_photos(ref_map, queries)
    radii = list(radii) if radii is not None else default_radii(q, refs)
    total = len(backends) * len(q) + 1
    done = 0

    def step() -> None:
        nonlocal done
        done += 1
        if progress is not None:
            progress(min(done / total, 1.0))

    runs = [score_backend(name, ref_map, q, refs, step) for name in backends]
    analyses = [analyse(run, q, refs) for run in runs]
    report: dict[str, Any] = {
        "map": ref_map.name,
        "protocol": "given queries" if queries is not None else "odd queries, even references",
        "n_queries": len(q),
        "n_references": len(refs),
        "n_excluded_unsequenced": len(ref_map.image_ids) - len(q) - len(refs)
        if not isinstance(queries, MapSource)
        else 0,
        "radii": radii,
        "backends": {r.name: summarise(r, a, radii) for r, a in zip(runs, analyses, strict=True)},
        "paper": {name: PAPER[name] for name in backends if name in PAPER},
    }
    # Each backend's summary is also a top-level key, so report.json reads per backend both as
    # report["surf"]["n1"] and as report["backends"]["surf"]["n1"].
    report.update(report["backends"])
    chosen = len(q) // 2 if figure_query is None else int(figure_query)
    files = write_tables(out, runs, analyses, q, refs, report)
    files += write_figures(out, runs, q, refs, chosen)
    report["figure_query"] = {
        "index": chosen,
        "id": int(q.ids[chosen]),
        "seq": int(q.sequences[chosen]),
    }
    report["files"] = sorted([*files, "report.md", "report.json"])
    write_report_md(out / "report.md", report)
    (out / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    step()
    return report
