"""The comparison's other figures, with their data (records as in ``app.evaluation.figures``).

The paper's text for these figures is not quoted in our sources, so each is our reading of its
place among the results (stated in report.md):

- 12, ``errors_v1.png``: every query's version-1 error (the closest of the four averages of
  the top 1..4 reference positions), one line per backend, queries in acquisition order;
- 13, ``errors_v2.png``: the same for version 2 (the best reference alone);
- 17-19, ``<b>_positions.png``: a top view of the map with each query's true camera and the
  position the service answers for it (the average of the top n that the map calibrated for
  that backend), joined by a line whose length is the error;
- extra, ``icp_bp_salient.png``: the map's 3D points from above and the salient points each
  ICP-BP variant keeps (thinning, the paper's Algorithm 1).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from app.evaluation.figures import pyplot, saved_figure

if TYPE_CHECKING:
    from app.evaluation.analysis import Analysis, BackendRun, Photos

PAPER_POSITIONS = {"surf": 17, "icp_bp": 18, "emd": 19}


def _x(q: Photos) -> np.ndarray:
    return q.sequences if np.all(q.sequences > 0) else np.arange(len(q))


def error_figure(
    out: Path,
    runs: list[BackendRun],
    analyses: list[Analysis],
    q: Photos,
    version: int,
) -> dict[str, Any]:
    plt = pyplot()
    x = _x(q)
    fig, ax = plt.subplots(figsize=(7.4, 3.8), dpi=100)
    data: dict[str, Any] = {"x": [int(v) for v in x]}
    for run, an in zip(runs, analyses, strict=True):
        err = an.avg_errors.min(axis=1) if version == 1 else an.errors
        ax.plot(x, err, lw=0.9, label=run.name)
        data[run.name] = [float(v) for v in err]
    ax.set_yscale("symlog", linthresh=1.0)
    what = "closest of the 4 averages" if version == 1 else "best reference alone"
    ax.set_title(f"Version {version}: error of each query ({what})")
    ax.set_xlabel("query number" if np.all(q.sequences > 0) else "query")
    ax.set_ylabel("error (map units)")
    ax.legend(loc="best", fontsize=7)
    return saved_figure(
        fig,
        out,
        f"errors_v{version}.png",
        number=11 + version,
        backend=None,
        shows=f"every query's version-{version} error ({what}) per backend, queries in "
        "acquisition order (our reading of the paper's figure)",
        data=data,
    )


def positions_figure(
    out: Path, run: BackendRun, an: Analysis, q: Photos, refs: Photos, n: int
) -> dict[str, Any]:
    plt = pyplot()
    estimate = an.averages[:, n - 1, :]
    err = an.avg_errors[:, n - 1]
    fig, ax = plt.subplots(figsize=(6.0, 6.0), dpi=100)
    ax.scatter(refs.positions[:, 0], refs.positions[:, 1], s=4, c="0.75", label="references")
    ax.scatter(q.positions[:, 0], q.positions[:, 1], s=6, c="k", label="queries (true)")
    segments = np.stack([q.positions[:, :2], estimate[:, :2]], axis=1)
    from matplotlib.collections import LineCollection

    lines = LineCollection(list(segments), array=err, cmap="plasma", linewidths=0.8)
    ax.add_collection(lines)
    ax.scatter(estimate[:, 0], estimate[:, 1], s=6, c="tab:orange", label="answered")
    fig.colorbar(lines, ax=ax, label="error (map units)", shrink=0.8)
    ax.set_aspect("equal", adjustable="datalim")
    label = "best reference" if n == 1 else f"mean of the top {n}"
    ax.set_title(
        f"{run.name}: true cameras and answers ({label})\nmedian error {np.median(err):.2f}",
        fontsize=10,
    )
    ax.set_xlabel("x (map units)")
    ax.set_ylabel("y (map units)")
    ax.legend(loc="upper right", fontsize=7)
    return saved_figure(
        fig,
        out,
        f"{run.name}_positions.png",
        number=PAPER_POSITIONS.get(run.name),
        backend=run.name,
        shows=f"{run.name}: a top view of each query's true camera and the position the "
        f"service answers ({label}, the average this map calibrated for it), joined by the "
        "error (our reading of the paper's figure)",
        data={
            "n": int(n),
            "truth": q.positions[:, :2].round(6).tolist(),
            "answer": estimate[:, :2].round(6).tolist(),
            "errors": [float(v) for v in err],
        },
    )


def salient_figure(out: Path, points: np.ndarray, masks: dict[str, np.ndarray]) -> dict[str, Any]:
    plt = pyplot()
    fig, axes = plt.subplots(1, len(masks), figsize=(5.0 * len(masks), 5.0), dpi=100)
    axes = np.atleast_1d(axes)
    for ax, (label, mask) in zip(axes, masks.items(), strict=True):
        ax.scatter(points[:, 0], points[:, 1], s=1, c="0.8")
        ax.scatter(points[mask, 0], points[mask, 1], s=5, c="tab:red")
        ax.set_title(f"{label}: {int(mask.sum())} of {len(points)} points salient")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (map units)")
        ax.set_ylabel("y (map units)")
    return saved_figure(
        fig,
        out,
        "icp_bp_salient.png",
        number=None,
        backend="icp_bp",
        shows="the map's 3D points from above (grey) and the salient points (red) that "
        "each ICP-BP variant compares",
        data={label: int(mask.sum()) for label, mask in masks.items()}
        | {"n_points": int(len(points))},
    )


def write_extra_figures(
    out: Path,
    runs: list[BackendRun],
    analyses: list[Analysis],
    q: Photos,
    refs: Photos,
    selected: dict[str, int],
    salient: tuple[np.ndarray, dict[str, np.ndarray]] | None,
) -> list[dict[str, Any]]:
    """Figures 12, 13, 17-19 and the salient-point figure; returns their records.

    selected: the calibrated average n per run name; salient: (map points (P, 3), masks by
    variant) when an ICP-BP run took part.
    """
    records = [
        error_figure(out, runs, analyses, q, 1),
        error_figure(out, runs, analyses, q, 2),
    ]
    for run, an in zip(runs, analyses, strict=True):
        records.append(positions_figure(out, run, an, q, refs, selected.get(run.name, 1)))
    if salient is not None:
        records.append(salient_figure(out, *salient))
    return records
