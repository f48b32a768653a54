"""PNG figures of the comparison (matplotlib, Agg backend; no display needed), with their data.

Every figure is returned as a record {"number", "file", "backend", "shows", "data"} that goes
into ``figures.json`` (the plotted values, so a reader or a test can check a figure against
the CSVs) and into report.md (what it shows). The paper's figures, by number:

- 9-11, ``<b>_matrix.png``: the query x reference score matrix divided by its mean, the
  paper's Equation 2. Queries and references are both in acquisition order, so the best
  matches form the diagonal, and photos of a second round around the building show as lines
  parallel to it.
- 14-16, ``<b>_query.png``: one query's scores against all references (the paper's image
  101 when the map has it), its true neighbours marked, and the peaks: the best reference and
  the strongest other local peaks, labelled with their reference numbers.
- 12-13, 17-19 and the extra figures: ``app.evaluation.figures_extra``.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.signal import find_peaks

if TYPE_CHECKING:
    from app.evaluation.analysis import BackendRun, Photos

PAPER_QUERY = 101  # the paper's Figures 14-16 show the scores of its image 101
MAX_PEAKS = 3  # other peaks marked beside the best one


def scaled_by_mean(scores: np.ndarray) -> np.ndarray:
    """(Q, R) float64 scores / mean(scores) (Equation 2); all-zero scores stay zero."""
    mean = float(np.mean(scores)) if scores.size else 0.0
    return scores / mean if mean != 0 else np.zeros_like(scores, dtype=np.float64)


# Said in report.json ("figures_missing"), report.md and on the command line when the PNGs
# are left out; the tables, CSVs and figures.json's values are written all the same.
NO_FIGURES = (
    "PNG figures left out: they need matplotlib, which this install does not have "
    "(pip install 'vpr-localize[figures]'); every table and CSV is written without it"
)


def can_draw() -> bool:
    """True when matplotlib imports (the 'figures' extra; the container image leaves it out)."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return False
    return True


def pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def saved_figure(
    fig: Any,
    out: Path,
    name: str,
    *,
    number: int | None,
    backend: str | None,
    shows: str,
    data: dict[str, Any],
) -> dict[str, Any]:
    """Lay ``fig`` out, write it to ``out/name`` and close it; returns the figure's entry of
    figures.json (its paper number or None, file, backend, what it shows, the values drawn)."""
    fig.tight_layout()
    fig.savefig(out / name)
    pyplot().close(fig)
    return {"number": number, "file": name, "backend": backend, "shows": shows, "data": data}


def choose_query(q: Photos, figure_query: int | None) -> int:
    """Index of the query of Figures 14-16: ``figure_query`` if given, else the paper's image
    101 when it is a query of this map, else the middle query."""
    if figure_query is not None:
        if not 0 <= figure_query < len(q):
            raise ValueError(f"figure query index must be in 0..{len(q) - 1}, got {figure_query}")
        return int(figure_query)
    hits = np.flatnonzero(q.sequences == PAPER_QUERY)
    return int(hits[0]) if hits.size else len(q) // 2


def score_peaks(row: np.ndarray, higher_is_better: bool) -> list[int]:
    """Reference columns of the best score, then of up to MAX_PEAKS other local peaks of the
    (R,) row in reference order, the most prominent first (for distances, the valleys)."""
    good = np.asarray(row, dtype=np.float64) * (1.0 if higher_is_better else -1.0)
    best = int(np.argmax(good))
    padded = np.concatenate([[-np.inf], good, [-np.inf]])
    found, props = find_peaks(padded, prominence=0)
    cols = found - 1
    order = np.argsort(-props["prominences"], kind="stable")
    others = [int(cols[i]) for i in order if int(cols[i]) != best]
    return [best, *others[:MAX_PEAKS]]


def _x_of(refs: Photos) -> tuple[np.ndarray, str]:
    if np.all(refs.sequences > 0):
        return refs.sequences, "reference number (acquisition order)"
    return np.arange(len(refs)), "reference (map order)"


def matrix_figure(out: Path, run: BackendRun, number: int | None) -> dict[str, Any]:
    plt = pyplot()
    scaled = scaled_by_mean(run.scores)
    fig, ax = plt.subplots(figsize=(6.4, 5.6), dpi=100)
    im = ax.imshow(scaled, aspect="auto", interpolation="nearest", cmap="viridis")
    better = "brighter" if run.higher_is_better else "darker"
    ax.set_title(f"{run.name}: scores / mean (Equation 2); {better} = closer")
    ax.set_xlabel("reference (acquisition order)")
    ax.set_ylabel("query (acquisition order)")
    fig.colorbar(im, ax=ax)
    return saved_figure(
        fig,
        out,
        f"{run.name}_matrix.png",
        number=number,
        backend=run.name,
        shows=f"{run.name}: every query's scores against every reference divided by their "
        "mean (Equation 2); the diagonal holds the neighbours, lines parallel to it the "
        "other round",
        data={
            "mean": float(np.mean(run.scores)),
            "shape": list(run.scores.shape),
            "min": float(scaled.min()),
            "max": float(scaled.max()),
        },
    )


def query_figure(
    out: Path, run: BackendRun, q: Photos, refs: Photos, chosen: int, number: int | None
) -> dict[str, Any]:
    plt = pyplot()
    x, xlabel = _x_of(refs)
    row = run.scores[chosen]
    peaks = score_peaks(row, run.higher_is_better)
    fig, ax = plt.subplots(figsize=(7.4, 3.8), dpi=100)
    ax.plot(x, row, lw=1.0, marker=".", ms=3, color="tab:blue")
    qs = int(q.sequences[chosen])
    neighbours: list[int] = []
    if qs > 0 and np.all(refs.sequences > 0):
        ax.axvline(qs, color="tab:red", ls="--", lw=1, label=f"query #{qs}")
        gaps = np.abs(refs.sequences - qs)
        neighbours = [int(c) for c in np.flatnonzero(gaps == gaps.min())]
        ax.plot(x[neighbours], row[neighbours], "s", mfc="none", color="tab:red", ms=7,
                label="true neighbours")  # fmt: skip
    for rank_, col in enumerate(peaks):
        marker = "o" if rank_ == 0 else "v"
        ax.plot([x[col]], [row[col]], marker, color="tab:orange" if rank_ == 0 else "tab:green")
        ax.annotate(f"#{int(x[col])}", (x[col], row[col]), textcoords="offset points",
                    xytext=(3, 6), fontsize=7)  # fmt: skip
    ax.plot([], [], "o", color="tab:orange", label="best (peak)")
    ax.plot([], [], "v", color="tab:green", label="other peaks")
    ax.legend(loc="best", fontsize=7)
    ax.set_title(f"{run.name}: scores of query {qs or chosen} against every reference")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("score (higher better)" if run.higher_is_better else "distance (lower better)")
    return saved_figure(
        fig,
        out,
        f"{run.name}_query.png",
        number=number,
        backend=run.name,
        shows=f"{run.name}: the scores of query #{qs or chosen} against every reference, its "
        "true neighbours (squares), the best reference and the strongest other peaks "
        "(labelled with their reference numbers)",
        data={
            "query_index": int(chosen),
            "query_id": int(q.ids[chosen]),
            "query_seq": qs,
            "x": [int(v) for v in x],
            "scores": [float(v) for v in row],
            "neighbours": [int(refs.ids[c]) for c in neighbours],
            "peaks": [
                {"ref_id": int(refs.ids[c]), "x": int(x[c]), "score": float(row[c])} for c in peaks
            ],
        },
    )


def write_figures(
    out: Path, runs: list[BackendRun], q: Photos, refs: Photos, chosen: int
) -> list[dict[str, Any]]:
    """Figures 9-11 and 14-16 of every backend into ``out``; returns their records."""
    if not 0 <= chosen < len(q):
        raise ValueError(f"figure query index must be in 0..{len(q) - 1}, got {chosen}")
    paper = {"surf": 0, "icp_bp": 1, "emd": 2}
    records = []
    for run in runs:
        k = paper.get(run.name)
        records.append(matrix_figure(out, run, None if k is None else 9 + k))
        records.append(query_figure(out, run, q, refs, chosen, None if k is None else 14 + k))
    return records
