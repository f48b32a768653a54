"""report.md of the comparison: Tables 6, 7 and 8 beside the paper's, and the files' columns."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from app.evaluation.analysis import __doc__ as columns_doc
from app.evaluation.paper import TITLES
from app.evaluation.tables import pct


def _md_table(header: list[str], rows: list[list[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def _ms(ms: float) -> str:
    return f"{ms / 1e3:.2f} s" if ms >= 1000 else f"{ms:.2f} ms"


def report_markdown(report: dict[str, Any]) -> str:
    """report.md: Tables 6, 7 and 8 of this map beside the paper's, and the files' columns."""
    names = list(report["backends"])
    ours = report["backends"]
    paper = report["paper"]
    cols = []
    for n in names:
        cols.append(f"{TITLES.get(n, n)} (this map)")
        if n in paper:
            cols.append(f"{TITLES.get(n, n)} (paper)")

    def row(label: str, mine: Any, theirs: Any) -> list[Any]:
        cells: list[Any] = [label]
        for n in names:
            cells.append(mine(ours[n]))
            if n in paper:
                cells.append(theirs(paper[n]))
        return cells

    t6 = [
        row(
            label,
            lambda s, k=k: s["best_average_counts"][k],
            lambda p, k=k: p["best_average_counts"][k],
        )
        for k, label in enumerate(["1st best alone", "mean of 2", "mean of 3", "mean of 4"])
    ]
    t7 = [
        row(
            "N1 (best is i+-1)",
            lambda s: pct(s["n1"], s["n_queries"]),
            lambda p: pct(p["n1"], p["n_queries"]),
        ),
        row(
            "N1+N2 (second neighbour)",
            lambda s: pct(s["n1_n2"], s["n_queries"]),
            lambda p: pct(p["n1_n2"], p["n_queries"]),
        ),
        row(
            "N1 by pose (best is one of the 2 nearest cameras)",
            lambda s: pct(s["n1_by_pose"], s["n_queries"]),
            lambda p: "n/a",
        ),
        row(
            "N1+N2 by pose (one of the 4 nearest)",
            lambda s: pct(s["n1_n2_by_pose"], s["n_queries"]),
            lambda p: "n/a",
        ),
    ]
    for r in report["radii"]:
        key = f"{r:g}"
        t7.append(
            row(
                f"best camera within {key} map units",
                lambda s, key=key: f"{100 * s['within_radius'][key]:.2f}%",
                lambda p: "n/a",
            )
        )
    t8 = [
        row(
            "mean time per query",
            lambda s: _ms(s["query_ms_mean"]),
            lambda p: _ms(p["query_ms_mean"]) + " (first 10)",
        ),
        row("median", lambda s: _ms(s["query_ms_median"]), lambda p: "n/a"),
        row("p95", lambda s: _ms(s["query_ms_p95"]), lambda p: "n/a"),
        row("preparation (once per map)", lambda s: f"{s['prepare_s']:.2f} s", lambda p: "n/a"),
    ]
    header = ["", *cols]
    parts = [
        f"# SURF / ICP-BP / EMD comparison on map `{report['map']}`",
        f"{report['n_queries']} queries against {report['n_references']} references "
        f"({report['protocol']}). The paper: 239 odd-numbered queries against 239 even-numbered "
        "references of one church, MATLAB on an i5-3210M laptop.",
        "## Table 6: which average of the top 1..4 references is closest to the camera",
        _md_table(header, t6),
        "## Table 7: recognition rate",
        _md_table(header, t7),
        "## Table 8: time per query",
        "Here the time of scoring one query against every reference from the map's stored data "
        "(features, points, histograms); the paper's includes its MATLAB feature extraction.",
        _md_table(header, t8),
        "## Files and their columns",
        "```text\n"
        + (columns_doc or "").split("Files written into the output folder", 1)[-1].strip()
        + "\n```",
        "Figures: " + ", ".join(f for f in report["files"] if f.endswith(".png")),
    ]
    return "\n\n".join(parts) + "\n"


def write_report_md(path: Path, report: dict[str, Any]) -> None:
    path.write_text(report_markdown(report))
