"""Files of the pose evaluation: report.json, queries.csv, error_cdf.png and report.md."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from app.evaluation.tables import write_rows_csv

QueryRow = Any  # app.evaluation.pose.QueryRow (a frozen dataclass; not imported: no loop)


def _fmt(v: Any, unit: str = "", scale: float = 1.0, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v * scale:.{digits}f}{unit}"


def write_cdf(path: Path, rows: list[QueryRow]) -> None:
    """Cumulative share of queries within each error, pose against retrieval (log axes)."""
    from app.evaluation.figures import pyplot

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), dpi=100)
    n = max(len(rows), 1)
    series = (
        ("position_error", "retrieval_position_error", "position error (map units)", 0.25),
        ("rotation_error_deg", "retrieval_rotation_error_deg", "rotation error (degrees)", 2.0),
    )
    for ax, (pose_key, retr_key, label, mark) in zip(axes, series, strict=True):
        for key, name in ((pose_key, "pose (PnP)"), (retr_key, "retrieval")):
            e = np.sort([getattr(r, key) for r in rows if math.isfinite(getattr(r, key))])
            if e.size:
                share = np.arange(1, e.size + 1) / n  # missing estimates never arrive
                ax.step(np.maximum(e, 1e-5), share, where="post", label=f"{name} ({e.size}/{n})")
        ax.axvline(mark, color="grey", linestyle=":", linewidth=1)
        ax.set_xscale("log")
        ax.set_ylim(0, 1.02)
        ax.set_xlabel(label)
        ax.set_ylabel("share of queries within")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(loc="lower right")
    fig.suptitle("error CDF: PnP pose against today's retrieval answer")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_markdown(path: Path, report: dict[str, Any], rows: list[QueryRow]) -> None:
    r, p = report["retrieval"], report
    rec = report["recognition"]
    lines = [
        f"# Pose evaluation: {report['map']['name']}",
        "",
        f"{report['n_queries']} queries against {report['map']['images']} references; "
        f"PnP failed or refused on {report['pnp_failed']}. Median time per query "
        f"{_fmt(report['query_ms_median'], ' ms', digits=0)} (pose step "
        f"{_fmt(report['pose_ms_median'], ' ms', digits=1)}).",
        "",
        "| estimate | position median | position p90 | rotation median | rotation p90 "
        "| within 0.25 m, 2 deg | within 0.5 m, 5 deg |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, s in (("pose (PnP)", p), ("retrieval (selected average)", r)):
        lines.append(
            f"| {name} | {_fmt(s['position_error_median'], ' cm', 100, 2)} "
            f"| {_fmt(s['position_error_p90'], ' cm', 100, 2)} "
            f"| {_fmt(s['rotation_error_median_deg'], ' deg')} "
            f"| {_fmt(s['rotation_error_p90_deg'], ' deg')} "
            f"| {_fmt(s['within_0_25m_2deg'], ' %', 100, 1)} "
            f"| {_fmt(s['within_0_5m_5deg'], ' %', 100, 1)} |"
        )
    lines += [
        "",
        "Medians and p90 over the queries with an estimate; shares over all queries. The "
        "retrieval answer's rotation is its best reference's.",
        "",
        f"Place recognition ({rec['rule']}): by votes {_fmt(rec['top1_votes'], ' %', 100, 1)}, "
        f"re-ranked by inliers {_fmt(rec['top1_reranked_by_inliers'], ' %', 100, 1)}.",
        "",
        "Covariance: the true camera centre lies inside the answer's 95 % ellipsoid for "
        f"{_fmt(p['coverage_95'], ' %', 100, 1)} of the posed queries, the true rotation for "
        f"{_fmt(p['coverage_95_orientation'], ' %', 100, 1)}.",
        "",
    ]
    chance = report.get("outside")
    if chance:
        lines += [
            "## Photos of other places",
            "",
            f"{chance['n_photos']} photos of places the map does not cover: PnP reached at most "
            f"{chance['pnp_inliers_max']} inliers (median "
            f"{_fmt(chance['pnp_inliers_median'], '', 1, 0)}, "
            f"p99 {_fmt(chance['pnp_inliers_p99'], '', 1, 1)}; floor {chance['floor']}); "
            f"{chance['posed']} posed, {chance['place_localized']} taken for a place by "
            "recognition (outside.csv).",
            "",
        ]
    if report["pose_refusals"]:
        lines += ["## Queries without a pose", ""]
        lines += [f"- {n} x {why or '(no reason)'}" for why, n in report["pose_refusals"].items()]
        lines.append("")
    lines += [
        "## Per query",
        "",
        "| query | position error | rotation error | inliers | reproj. px | retrieval error "
        "| top 1 | re-ranked top 1 | ms |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for q in rows:
        lines.append(
            f"| {q.name} | {_fmt(q.position_error, ' cm', 100, 2)} "
            f"| {_fmt(q.rotation_error_deg, ' deg')} | {q.inliers} "
            f"| {_fmt(q.reprojection_px, '', 1, 2)} "
            f"| {_fmt(q.retrieval_position_error, ' cm', 100, 1)} | {q.top1} "
            f"| {q.top1_reranked} | {q.query_ms:.0f} |"
        )
    missing = report.get("figures_missing")
    lines += ["", f"{missing}." if missing else "![error CDF](error_cdf.png)", ""]
    path.write_text("\n".join(lines))


def write_outputs(
    out: Path, report: dict[str, Any], rows: list[QueryRow], outside: list[Any] | None = None
) -> list[str]:
    """Write the four files into ``out`` (created; three without matplotlib), and
    outside.csv with photos of other places; returns their names."""
    from app.evaluation.figures import NO_FIGURES, can_draw

    out.mkdir(parents=True, exist_ok=True)
    files = ["report.json", "queries.csv", "error_cdf.png", "report.md"]
    write_rows_csv(out / "queries.csv", rows)
    if outside:
        write_rows_csv(out / "outside.csv", outside)
        files.insert(2, "outside.csv")
    if can_draw():
        write_cdf(out / "error_cdf.png", rows)
    else:  # without matplotlib: the same files but the PNG, and a note saying so
        files.remove("error_cdf.png")
        report["figures_missing"] = NO_FIGURES
    write_markdown(out / "report.md", report, rows)
    doc = {**report, "files": files}
    (out / "report.json").write_text(json.dumps(doc, indent=1, allow_nan=False, default=str))
    return files
