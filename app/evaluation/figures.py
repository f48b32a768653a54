"""PNG figures of the comparison (matplotlib, Agg backend; no display needed).

- ``<b>_matrix.png``: the query x reference score matrix divided by its mean, the paper's
  Equation 2 (Figures 9-11). Queries and references are both in acquisition order, so the
  best matches form the diagonal, and photos of a second round around the building show as
  lines parallel to it.
- ``<b>_query.png``: one query's scores against all references, its neighbours marked
  (Figures 14-16).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from app.evaluation.analysis import BackendRun, Photos


def scaled_by_mean(scores: np.ndarray) -> np.ndarray:
    """(Q, R) float64 scores / mean(scores) (Equation 2); all-zero scores stay zero."""
    mean = float(np.mean(scores)) if scores.size else 0.0
    return scores / mean if mean != 0 else np.zeros_like(scores, dtype=np.float64)


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def write_figures(
    out: Path, runs: list[BackendRun], q: Photos, refs: Photos, chosen: int
) -> list[str]:
    """Both figures of every backend into ``out``; returns the file names."""
    plt = _pyplot()
    if not 0 <= chosen < len(q):
        raise ValueError(f"figure query index must be in 0..{len(q) - 1}, got {chosen}")
    files: list[str] = []
    for run in runs:
        scaled = scaled_by_mean(run.scores)
        fig, ax = plt.subplots(figsize=(6.4, 5.6), dpi=100)
        im = ax.imshow(scaled, aspect="auto", interpolation="nearest", cmap="viridis")
        better = "brighter" if run.higher_is_better else "darker"
        ax.set_title(f"{run.name}: scores / mean (Equation 2); {better} = closer")
        ax.set_xlabel("reference (acquisition order)")
        ax.set_ylabel("query (acquisition order)")
        fig.colorbar(im, ax=ax)
        fig.tight_layout()
        name = f"{run.name}_matrix.png"
        fig.savefig(out / name)
        plt.close(fig)
        files.append(name)

        fig, ax = plt.subplots(figsize=(7.0, 3.6), dpi=100)
        x = refs.sequences if np.all(refs.sequences > 0) else np.arange(len(refs))
        ax.plot(x, run.scores[chosen], lw=1.0, marker=".", ms=3)
        qs = int(q.sequences[chosen])
        if qs > 0 and np.all(refs.sequences > 0):
            ax.axvline(qs, color="tab:red", ls="--", lw=1, label=f"query #{qs}")
            ax.legend(loc="best")
        key = -run.scores[chosen] if run.higher_is_better else run.scores[chosen]
        best = int(np.argmin(key))
        ax.plot([x[best]], [run.scores[chosen, best]], "o", color="tab:orange")
        ax.set_title(f"{run.name}: scores of query {qs or chosen} against every reference")
        ax.set_xlabel("reference sequence number" if x is refs.sequences else "reference")
        ax.set_ylabel("score (higher better)" if run.higher_is_better else "distance")
        fig.tight_layout()
        name = f"{run.name}_query.png"
        fig.savefig(out / name)
        plt.close(fig)
        files.append(name)
    return files
