"""CSV tables of the comparison (columns documented in ``app.evaluation.analysis``)."""

from __future__ import annotations

import csv
import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from app.evaluation.analysis import Analysis, BackendRun, Photos


def v1_header() -> list[str]:
    cols = ["query_id", "query_seq", "query_label", "query_x", "query_y", "query_z"]
    for k in range(1, 5):
        cols += [f"best{k}_{c}" for c in ("id", "seq", "label", "score", "x", "y", "z")]
    for k in range(1, 5):
        cols += [f"avg{k}_x", f"avg{k}_y", f"avg{k}_z", f"avg{k}_error", f"avg{k}_score"]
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


def write_rows_csv(path: Path, rows: Sequence[Any]) -> None:
    """One line per row (frozen dataclasses of one kind), their fields as the columns; None
    is written as an empty cell. No rows: a header ``name`` only."""
    fields = [f.name for f in dataclasses.fields(rows[0])] if rows else ["name"]
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields, lineterminator="\n")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if v is None else v) for k, v in dataclasses.asdict(r).items()})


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
            row.append(_exact(an.avg_scores[i, k]))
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


def version_excerpt(
    an: Analysis, q: Photos, refs: Photos, indices: Sequence[int]
) -> list[dict[str, Any]]:
    """Rows of Tables 2-5 for the given query indices (report.md shows a few of them)."""
    label = q.sequences if np.all(q.sequences > 0) else q.ids
    ref_label = refs.sequences if np.all(refs.sequences > 0) else refs.ids
    return [
        {
            "query": int(label[i]),
            "best": [int(ref_label[c]) for c in an.top[i]],
            "avg_errors": [float(v) for v in an.avg_errors[i]],
            "avg_scores": [float(v) for v in an.avg_scores[i]],
            "min_error": float(an.avg_errors[i].min()),
            "best_average": int(an.best_average[i]),
            "v2_error": float(an.errors[i]),
        }
        for i in indices
    ]


def pct(n: int, total: int) -> str:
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
                _f(s["query_ms_first10_mean"]),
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
        t8.append([name, "paper", 10, "", "", "", _f(p["query_ms_mean"]), ""])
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
            "query_ms_first10_mean",
            "prepare_s",
        ],
        t8,
    )
    return [*files, "table6.csv", "table7.csv", "table8.csv"]


def write_refusal_csv(out: Path, refusal: dict[str, Any]) -> str:
    """refusal.csv: one row per outside photo, then per backend refused (1/0) and reason."""
    names = list(refusal["backends"])
    header = ["photo", "kind"]
    for b in names:
        header += [f"{b}_refused", f"{b}_reason"]
    rows = []
    for photo in refusal["outside_photos"]:
        row: list[Any] = [photo, "outside"]
        for b in names:
            verdict = refusal["backends"][b]["outside"][photo]
            row += [int(verdict["refused"]), verdict["reason"]]
        rows.append(row)
    own: list[Any] = ["(the comparison's queries)", "own"]
    for b in names:
        entry = refusal["backends"][b]
        own += [entry["own_refused"], f"of {entry['own_queries']}"]
    rows.append(own)
    _write_csv(out / "refusal.csv", header, rows)
    return "refusal.csv"


def read_csv(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    """(header, rows as dicts) of a CSV written here."""
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        return list(reader.fieldnames or []), list(reader)
