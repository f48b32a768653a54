"""Files of ``evaluate places``: report.json, queries.csv, precision_recall.png, report.md."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from app.evaluation.tables import write_rows_csv

PlaceRow = Any  # app.evaluation.places.PlaceRow (a frozen dataclass; not imported: no loop)


def pr_curve(confidence: np.ndarray, correct: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(recall (N,), precision (N,)) after each answer ranked by confidence."""
    n = max(len(correct), 1)
    order = np.argsort(-np.asarray(confidence, np.float64), kind="stable")
    hits = np.asarray(correct, bool)[order]
    cum = np.cumsum(hits)
    return cum / n, cum / np.arange(1, len(hits) + 1)


def write_pr(path: Path, rows: list[PlaceRow], report: dict[str, Any]) -> None:
    """The precision-recall curve of the top match's confidence, and the localized point."""
    from app.evaluation.figures import pyplot

    plt = pyplot()

    conf = np.array([r.confidence for r in rows])
    ok = np.array([r.recognised for r in rows])
    recall, precision = pr_curve(conf, ok)
    fig, ax = plt.subplots(figsize=(5.5, 4.5), dpi=100)
    ax.plot(recall, precision, drawstyle="steps-post", label=f"AUC {report['auc_pr']:.3f}")
    if report["localized"]:
        ax.plot(
            report["localized_correct"] / max(report["n_queries"], 1), report["precision"], "o",
            color="tab:red", label=f"localized: true ({report['localized']} answers)",
        )  # fmt: skip
    ax.axhline(0.98, color="grey", linestyle=":", linewidth=1)
    ax.set_xlim(0, 1.0)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("recall (share of all queries answered right)")
    ax.set_ylabel("precision")
    ax.set_title("queries ranked by the top match's confidence")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_markdown(
    path: Path, report: dict[str, Any], rows: list[PlaceRow], meta: dict[str, Any]
) -> None:
    prec = report["precision"]
    lines = [
        f"# Place recognition: {meta['map']}",
        "",
        f"{report['n_queries']} queries against {meta['images']} references (backend "
        f"{meta['backend']}, features {report.get('features', 'surf')}); a query is "
        "recognised when the top match lies within "
        f"{meta['tolerance']:g} map units of its true position.",
        "",
        "| recall@1 | recall@5 | localized | of which right | precision | recall at that "
        "precision | ECE | AUC-PR | ms / query |",
        "|---|---|---|---|---|---|---|---|---|",
        f"| {report['recall_at_1']:.3f} | {report['recall_at_5']:.3f} | {report['localized']} "
        f"| {report['localized_correct']} | {'-' if prec is None else f'{prec:.3f}'} "
        f"| {report['recall_at_precision']:.3f} | {report['ece']:.3f} "
        f"| {report['auc_pr']:.3f} | {report['query_ms_median']:.0f} |",
        "",
        f"Medians per query: search and fusion {report['search_ms_median']:.1f} ms, of which "
        f"the k-NN search {report['knn_ms_median']:.1f} ms.",
        "",
        f"{report['figures_missing']}." if report.get("figures_missing") else
        "`precision_recall.png`: queries ranked by the top match's confidence; the red point "
        "is the service's own decision (`localized: true`). `reliability.png`: the share of "
        "answers right against their confidence (10 bins; calibrated on the diagonal).",
        "`queries.csv`: one row per query.",
    ]  # fmt: skip
    wrong = [r for r in rows if r.localized and not r.recognised]
    if wrong:
        lines += ["", "Answers given as `localized: true` that were wrong:", ""]
        lines += [
            f"- {r.name}: answered {r.top1} ({r.distance:.3g} map units off, {r.inliers} "
            f"inliers, confidence {r.confidence:.2f})"
            for r in wrong[:20]
        ]
    path.write_text("\n".join(lines) + "\n")


def write_outputs(
    out: Path,
    report: dict[str, Any],
    rows: list[PlaceRow],
    ref_map: Any,
    tolerance: float,
    backend: str,
) -> list[str]:
    """Write the four files into ``out`` (created; three without matplotlib, and the report
    then says so under ``figures_missing``, as ``evaluate`` and ``evaluate pose`` do); returns
    their names."""
    from app.evaluation.calibration import reliability, write_reliability
    from app.evaluation.figures import NO_FIGURES, can_draw

    out.mkdir(parents=True, exist_ok=True)
    files = ["report.json", "queries.csv", "precision_recall.png", "reliability.png", "report.md"]
    write_rows_csv(out / "queries.csv", rows)
    if can_draw():
        write_pr(out / "precision_recall.png", rows, report)
        conf = np.array([r.confidence for r in rows])
        ok = np.array([r.recognised for r in rows])
        write_reliability(out / "reliability.png", {"single frame": reliability(conf, ok)})
    else:
        files.remove("precision_recall.png")
        files.remove("reliability.png")
        report["figures_missing"] = NO_FIGURES
    (out / "report.json").write_text(json.dumps(report, indent=1) + "\n")
    meta = {"map": ref_map.name, "images": len(ref_map.image_ids), "backend": backend,
            "tolerance": tolerance}  # fmt: skip
    write_markdown(out / "report.md", report, rows, meta)
    return files
