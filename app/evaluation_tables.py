"""CSV tables and report.md of the comparison (columns documented in ``app.evaluation``)."""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from app.evaluation import Analysis, BackendRun, Photos

TITLES = {"surf": "SURF", "icp_bp": "ICP-BP", "emd": "EMD"}

# The paper's results (239 queries, MATLAB on an i5-3210M laptop), quoted in issue 5.
PAPER: dict[str, dict[str, Any]] = {
    "surf": {
        "n1": 215,
        "n1_n2": 227,
        "n_queries": 239,
        "best_average_counts": [117, 98, 17, 12],
        "query_ms_mean": 1650.0,
    },
    "icp_bp": {
        "n1": 149,
        "n1_n2": 169,
        "n_queries": 239,
        "best_average_counts": [112, 67, 21, 34],
        "query_ms_mean": 205_580.0,
    },
    "emd": {
        "n1": 114,
        "n1_n2": 146,
        "n_queries": 239,
        "best_average_counts": [111, 69, 29, 30],
        "query_ms_mean": 11_770.0,
    },
}


def v1_header() -> list[str]:
    cols = ["query_id", "query_seq", "query_label", "query_x", "query_y", "query_z"]
    for k in range(1, 5):
        cols += [f"best{k}_{c}" for c in ("id", "seq", "label", "score", "x", "y", "z")]
    for k in range(1, 5):
        cols += [f"avg{k}_x", f"avg{k}_y", f"avg{k}_z", f"avg{k}_error"]
    return [*cols, "min_error", "best_average"]


V2_HEADER = [
    "query_id",
    "query_seq",
    "query_label",
    "best_id",
    "best_seq",
    "best_label",
    "best_score",
    "best_x",
    "best_y",
    "best_z",
    "error",
    "neighbour_order",
    "query_ms",
]


def _write_csv(path: Path, header: Sequence[str], rows: list[list[Any]]) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        writer.writerows(rows)


def _f(x: float) -> str:
    return f"{float(x):.6g}"


def _exact(x: float) -> str:
    """Scores keep every digit, so a CSV reader sees the same order and ties."""
    return repr(float(x))


def _query_cells(q: Photos, i: int) -> list[Any]:
    return [int(q.ids[i]), int(q.sequences[i]), q.labels[i], *map(_f, q.positions[i])]


def _ref_cells(refs: Photos, col: int, score: float) -> list[Any]:
    return [
        int(refs.ids[col]),
        int(refs.sequences[col]),
        refs.labels[col],
        _exact(score),
        *map(_f, refs.positions[col]),
    ]


def write_backend_csvs(
    out: Path, run: BackendRun, an: Analysis, q: Photos, refs: Photos
) -> list[str]:
    """<b>_v1.csv, <b>_v2.csv and <b>_scores.csv of one backend; returns their names."""
    v1, v2 = [], []
    for i in range(len(q)):
        row = _query_cells(q, i)
        for col in an.top[i]:
            row += _ref_cells(refs, int(col), run.scores[i, col])
        for k in range(4):
            row += [*map(_f, an.averages[i, k]), _f(an.avg_errors[i, k])]
        v1.append([*row, _f(an.avg_errors[i].min()), int(an.best_average[i])])
        best = int(an.top[i, 0])
        v2.append(
            [
                *_query_cells(q, i)[:3],
                *_ref_cells(refs, best, run.scores[i, best]),
                _f(an.errors[i]),
                int(an.neighbour_order[i]),
                f"{run.query_ms[i]:.3f}",
            ]
        )
    names = [f"{run.name}_v1.csv", f"{run.name}_v2.csv", f"{run.name}_scores.csv"]
    _write_csv(out / names[0], v1_header(), v1)
    _write_csv(out / names[1], V2_HEADER, v2)
    score_rows = [[int(q.ids[i]), *map(_exact, run.scores[i])] for i in range(len(q))]
    _write_csv(out / names[2], ["query_id", *[f"ref_{int(r)}" for r in refs.ids]], score_rows)
    return names


def _pct(n: int, total: int) -> str:
    return f"{n} ({100.0 * n / total:.2f}%)" if total else str(n)


def write_tables(
    out: Path,
    runs: list[BackendRun],
    analyses: list[Analysis],
    q: Photos,
    refs: Photos,
    report: dict[str, Any],
) -> list[str]:
    """Every CSV of the comparison; returns the file names written."""
    files: list[str] = []
    for run, an in zip(runs, analyses, strict=True):
        files += write_backend_csvs(out, run, an, q, refs)
    radii = [f"{r:g}" for r in report["radii"]]
    t6, t7, t8 = [], [], []
    for name, s in report["backends"].items():
        t6.append([name, "this map", *s["best_average_counts"]])
        t7.append(
            [
                name,
                "this map",
                s["n_queries"],
                s["n1"],
                _f(s["n1_accuracy"]),
                s["n1_n2"],
                _f(s["n1_n2_accuracy"]),
                *[_f(s["within_radius"][r]) for r in radii],
            ]
        )
        t8.append(
            [
                name,
                "this map",
                s["n_queries"],
                _f(s["query_ms_mean"]),
                _f(s["query_ms_median"]),
                _f(s["query_ms_p95"]),
                _f(s["prepare_s"]),
            ]
        )
    for name, p in report["paper"].items():
        n = p["n_queries"]
        t6.append([name, "paper", *p["best_average_counts"]])
        t7.append(
            [
                name,
                "paper",
                n,
                p["n1"],
                _f(p["n1"] / n),
                p["n1_n2"],
                _f(p["n1_n2"] / n),
                *[""] * len(radii),
            ]
        )
        t8.append([name, "paper", 10, _f(p["query_ms_mean"]), "", "", ""])
    _write_csv(out / "table6.csv", ["backend", "source", "top1", "mean2", "mean3", "mean4"], t6)
    _write_csv(
        out / "table7.csv",
        [
            "backend",
            "source",
            "n_queries",
            "n1",
            "n1_accuracy",
            "n1_n2",
            "n1_n2_accuracy",
            *[f"within_{r}" for r in radii],
        ],
        t7,
    )
    _write_csv(
        out / "table8.csv",
        [
            "backend",
            "source",
            "n_timed",
            "query_ms_mean",
            "query_ms_median",
            "query_ms_p95",
            "prepare_s",
        ],
        t8,
    )
    return [*files, "table6.csv", "table7.csv", "table8.csv"]


def _md_table(header: list[str], rows: list[list[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def _ms(ms: float) -> str:
    return f"{ms / 1e3:.2f} s" if ms >= 1000 else f"{ms:.2f} ms"


def report_markdown(report: dict[str, Any]) -> str:
    """report.md: Tables 6, 7 and 8 of this map beside the paper's, and the files' columns."""
    from app.evaluation import __doc__ as columns_doc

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
            lambda s: _pct(s["n1"], s["n_queries"]),
            lambda p: _pct(p["n1"], p["n_queries"]),
        ),
        row(
            "N1+N2 (second neighbour)",
            lambda s: _pct(s["n1_n2"], s["n_queries"]),
            lambda p: _pct(p["n1_n2"], p["n_queries"]),
        ),
        row(
            "N1 by pose (best is one of the 2 nearest cameras)",
            lambda s: _pct(s["n1_by_pose"], s["n_queries"]),
            lambda p: "n/a",
        ),
        row(
            "N1+N2 by pose (one of the 4 nearest)",
            lambda s: _pct(s["n1_n2_by_pose"], s["n_queries"]),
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


def read_csv(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    """(header, rows as dicts) of a CSV written here."""
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        return list(reader.fieldnames or []), list(reader)


def as_float(rows: list[dict[str, str]], col: str) -> np.ndarray:
    return np.array([float(r[col]) for r in rows], dtype=np.float64)
