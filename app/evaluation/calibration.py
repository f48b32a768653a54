"""Whether a confidence means what it says: expected calibration error and reliability.

Of the answers given confidence c, a share c should be right. The answers are put in
``bins`` equal-width bins of their confidence (0-0.1, ..., 0.9-1.0); the expected calibration
error is the mean over bins, weighted by their share of the answers, of |share right - mean
confidence| (Guo et al., "On calibration of modern neural networks", ICML 2017; Naeini et al.
2015). The reliability diagram draws the share right against the mean confidence per bin.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

BINS = 10


@dataclass(frozen=True)
class Reliability:
    """Per bin (B,): count, mean confidence and share right (NaN for empty bins); edges
    (B + 1,); ece, the expected calibration error."""

    edges: np.ndarray
    count: np.ndarray
    confidence: np.ndarray
    accuracy: np.ndarray
    ece: float


def reliability(confidence: np.ndarray, correct: np.ndarray, bins: int = BINS) -> Reliability:
    """The reliability of (N,) confidences in [0, 1] against (N,) right / wrong answers."""
    c = np.clip(np.asarray(confidence, np.float64).reshape(-1), 0.0, 1.0)
    ok = np.asarray(correct, bool).reshape(-1)
    if c.shape != ok.shape:
        raise ValueError(f"{c.size} confidences for {ok.size} answers")
    if bins < 1:
        raise ValueError(f"bins must be >= 1, got {bins}")
    edges = np.linspace(0.0, 1.0, bins + 1)
    which = np.minimum((c * bins).astype(np.int64), bins - 1)
    count = np.bincount(which, minlength=bins).astype(np.int64)
    with np.errstate(invalid="ignore", divide="ignore"):
        conf = np.bincount(which, weights=c, minlength=bins) / count
        acc = np.bincount(which, weights=ok.astype(np.float64), minlength=bins) / count
    used = count > 0
    ece = float((count[used] * np.abs(acc[used] - conf[used])).sum() / max(c.size, 1))
    return Reliability(edges, count, conf, acc, ece)


def expected_calibration_error(
    confidence: np.ndarray, correct: np.ndarray, bins: int = BINS
) -> float:
    """``reliability(...).ece``; 0 for no answers."""
    return reliability(confidence, correct, bins).ece


def write_reliability(path: Path, curves: Mapping[str, Reliability], title: str = "") -> None:
    """The reliability diagram of one or more confidences (name -> ``Reliability``): share
    right against mean confidence per bin, marker area by count, the diagonal for reference."""
    from app.evaluation.figures import pyplot

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.0, 5.0), dpi=100)
    ax.plot([0, 1], [0, 1], color="grey", linestyle=":", linewidth=1, label="calibrated")
    for name, rel in curves.items():
        used = rel.count > 0
        line = ax.plot(
            rel.confidence[used], rel.accuracy[used], "-", linewidth=1,
            label=f"{name} (ECE {rel.ece:.3f}, {int(rel.count.sum())} answers)",
        )[0]  # fmt: skip
        size = 20 + 200 * rel.count[used] / max(int(rel.count.max()), 1)
        ax.scatter(rel.confidence[used], rel.accuracy[used], s=size, color=line.get_color())
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("confidence (mean of the bin)")
    ax.set_ylabel("share of the answers that were right")
    ax.set_title(title or "reliability: of the answers given confidence c, a share c right")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
