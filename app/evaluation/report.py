"""report.md of the comparison: Tables 2-8 beside the paper's, refusals, figures, the files.

The sections beyond Tables 6-8 (version excerpts, refusals, jitter on/off, figures) are in
``app.evaluation.report_sections``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from app.evaluation import report_sections as sections
from app.evaluation.analysis import __doc__ as columns_doc
from app.evaluation.paper import title
from app.evaluation.report_sections import md_table
from app.evaluation.tables import pct


def ms(value: float) -> str:
    return f"{value / 1e3:.2f} s" if value >= 1000 else f"{value:.2f} ms"


Cell = Callable[[dict[str, Any]], Any]


class Columns:
    """This map's runs, each followed by the paper's column when the paper has one."""

    def __init__(self, report: dict[str, Any]) -> None:
        self.names = list(report["backends"])
        self.ours = report["backends"]
        self.paper = report["paper"]
        self.header = [""]
        for n in self.names:
            self.header.append(f"{title(n)} (this map)")
            if n in self.paper:
                self.header.append(f"{title(n)} (paper)")

    def row(self, label: str, mine: Cell, theirs: Cell) -> list[Any]:
        cells: list[Any] = [label]
        for n in self.names:
            cells.append(mine(self.ours[n]))
            if n in self.paper:
                cells.append(theirs(self.paper[n]))
        return cells


def _count(k: int) -> Cell:
    return lambda s: s["best_average_counts"][k]


def _within(key: str) -> Cell:
    return lambda s: f"{100 * s['within_radius'][key]:.2f}%"


def table6(c: Columns) -> list[list[Any]]:
    labels = ["1st best alone", "mean of 2", "mean of 3", "mean of 4"]
    return [c.row(label, _count(k), _count(k)) for k, label in enumerate(labels)]


def table7(c: Columns, radii: list[float]) -> list[list[Any]]:
    na: Cell = lambda p: "n/a"  # noqa: E731
    rows = [
        c.row(
            "N1 (best is i+-1)",
            lambda s: pct(s["n1"], s["n_queries"]),
            lambda p: pct(p["n1"], p["n_queries"]),
        ),
        c.row(
            "N1+N2 (second neighbour)",
            lambda s: pct(s["n1_n2"], s["n_queries"]),
            lambda p: pct(p["n1_n2"], p["n_queries"]),
        ),
        c.row(
            "N1 by pose (best is one of the 2 nearest cameras)",
            lambda s: pct(s["n1_by_pose"], s["n_queries"]),
            na,
        ),
        c.row(
            "N1+N2 by pose (one of the 4 nearest)",
            lambda s: pct(s["n1_n2_by_pose"], s["n_queries"]),
            na,
        ),
        c.row("queries with no answer (all scores equal)", lambda s: s["n_undecided"], na),
    ]
    for r in radii:
        key = f"{r:g}"
        rows.append(c.row(f"best camera within {key} map units", _within(key), na))
    return rows


def table8(c: Columns) -> list[list[Any]]:
    na: Cell = lambda p: "n/a"  # noqa: E731
    return [
        c.row(
            "mean of the first 10 queries",
            lambda s: ms(s["query_ms_first10_mean"]),
            lambda p: ms(p["query_ms_mean"]),
        ),
        c.row("mean time per query", lambda s: ms(s["query_ms_mean"]), na),
        c.row("median", lambda s: ms(s["query_ms_median"]), na),
        c.row("p95", lambda s: ms(s["query_ms_p95"]), na),
        c.row("preparation (once per map)", lambda s: f"{s['prepare_s']:.2f} s", na),
    ]


def report_markdown(report: dict[str, Any]) -> str:
    """report.md: every table and figure of the comparison beside the paper's."""
    c = Columns(report)
    parts = [
        f"# SURF / ICP-BP / EMD comparison on map `{report['map']}`",
        f"{report['n_queries']} queries against {report['n_references']} references "
        f"({report['protocol']}). The paper: 239 odd-numbered queries against 239 even-numbered "
        "references of one church, MATLAB on an i5-3210M laptop."
        + sections.photometric_line(report),
        *sections.versions(report),
        "## Table 6: which average of the top 1..4 references is closest to the camera",
        md_table(c.header, table6(c)),
        "## Table 7: recognition rate",
        md_table(c.header, table7(c, report["radii"])),
        *sections.icp_variants(report),
        *sections.versus(report),
        "## Table 8: time per query",
        "Here the time of scoring one query against every reference from the map's stored data "
        "(features, points, histograms); the paper's includes its MATLAB feature extraction, "
        "and it timed its first 10 queries.",
        md_table(c.header, table8(c)),
        *sections.refusals(report),
        *sections.figures(report),
        "## Files and their columns",
        "```text\n"
        + (columns_doc or "").split("Files written into the output folder", 1)[-1].strip()
        + "\n```",
    ]
    return "\n\n".join(p for p in parts if p) + "\n"


def write_report_md(path: Path, report: dict[str, Any]) -> None:
    path.write_text(report_markdown(report))
