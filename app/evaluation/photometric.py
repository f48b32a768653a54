"""What the photometric jitter does to each backend: this comparison beside another one.

``--versus DIR`` sets an earlier comparison (its report.json) beside this one: typically the
same scene rendered with the photometric jitter off (``python -m app scene render
--exposure-jitter 0 --gamma-jitter 0 --white-balance-jitter 0``). When the two maps hold the
same views (same acquisition numbers and camera positions), the grey-level histograms of each
view in both renders also measure the jitter directly, against what EMD has to see:

- tone: Equation 1 between a view's photo in one render and the same view in the other (the
  renders draw the same noise and blur, so this is the tone change alone);
- view: Equation 1 between a photo and its next neighbour (one step along its round) in the
  same render, i.e. the change that EMD must recognise.

When tone is comparable to or above view, a photo's nearest histogram is set by its tone
curve rather than by where it was taken.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from app.backends.emd import emd_distances
from app.errors import InvalidSource
from app.evaluation.figures import pyplot, saved_figure
from app.maps.model import ReferenceMap


def read_report(folder: Path) -> dict[str, Any]:
    path = Path(folder) / "report.json"
    try:
        report: dict[str, Any] = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise InvalidSource(f"{path}: not a comparison report ({exc})") from exc
    return report


def source_photometric(ref_map: ReferenceMap) -> dict[str, float] | None:
    """The photometric jitter of the scene a map was built from (its scene.json, or the
    preset of the default map's recipe), if known."""
    meta = ref_map.meta or {}
    source = meta.get("source")
    try:
        scene = json.loads((Path(source) / "scene.json").read_text()) if source else {}
    except (OSError, ValueError):
        scene = {}
    recipe_scene = (meta.get("recipe") or {}).get("scene")
    if not scene and isinstance(recipe_scene, dict):  # the default map drops its render
        from app.scene import PRESETS

        preset = PRESETS.get(str(recipe_scene.get("preset", "")))
        return dict(preset.photometric) if preset is not None else None
    photometric = scene.get("photometric")
    if isinstance(photometric, dict):
        return {k: float(v) for k, v in photometric.items()}
    config = scene.get("config", {})
    if "exposure" in config:  # scenes rendered before the jitter was configurable
        return {"exposure": float(config["exposure"]), "gamma": 0.08, "white_balance": 0.03}
    return None


def _normalised(hists: np.ndarray) -> np.ndarray:
    h = np.asarray(hists, dtype=np.float64)
    sums = h.sum(axis=1, keepdims=True)
    return np.divide(h, sums, out=np.zeros_like(h), where=sums > 0)


def _by_sequence(ref_map: ReferenceMap) -> tuple[np.ndarray, ...]:
    """(sequences, histograms, positions, rounds) of the map's photos in acquisition order."""
    ids = np.asarray(ref_map.image_ids, dtype=np.int64)
    records = [ref_map.image(int(i)) for i in ids]
    seq = np.array([r.sequence for r in records], dtype=np.int64)
    rounds = np.array([r.round for r in records], dtype=np.int64)
    order = np.argsort(seq, kind="stable")
    hists = _normalised(np.asarray(ref_map.histograms))[order]
    pos = np.asarray(ref_map.positions, dtype=np.float64)[order]
    return seq[order], hists, pos, rounds[order]


def tone_and_view(this: ReferenceMap, other: ReferenceMap) -> dict[str, Any] | None:
    """Per view, Equation 1 of the tone change and of one step of view change (module
    docstring); None when the two maps do not hold the same views."""
    seq_a, hist_a, pos_a, rounds = _by_sequence(this)
    seq_b, hist_b, pos_b, _ = _by_sequence(other)
    if len(seq_a) < 3 or not np.array_equal(seq_a, seq_b) or not np.allclose(pos_a, pos_b):
        return None
    tone = np.array([emd_distances(a, b[None])[0] for a, b in zip(hist_a, hist_b, strict=True)])
    step = np.linalg.norm(np.diff(pos_a, axis=0), axis=1)
    if np.all(rounds > 0):
        same_round = rounds[1:] == rounds[:-1]
    else:  # rounds unknown: a jump far above the typical step starts a new one
        same_round = step <= 3.0 * np.median(step)
    view_a = np.array([emd_distances(hist_a[i], hist_a[i + 1][None])[0] for i in range(len(step))])
    view_b = np.array([emd_distances(hist_b[i], hist_b[i + 1][None])[0] for i in range(len(step))])
    keep = np.flatnonzero(same_round)
    return {
        "sequences": [int(s) for s in seq_a],
        "tone": [float(v) for v in tone],
        "view_this": [float(v) for v in view_a],
        "view_other": [float(v) for v in view_b],
        "same_round_steps": [int(i) for i in keep],
        "tone_median": float(np.median(tone)),
        "view_this_median": float(np.median(view_a[keep])),
        "view_other_median": float(np.median(view_b[keep])),
        "tone_above_view_other": float(np.mean(tone[keep] > view_b[keep])),
    }


def photometric_figure(out: Path, evidence: dict[str, Any], labels: tuple[str, str]) -> dict:
    plt = pyplot()
    seq = np.asarray(evidence["sequences"])
    keep = np.asarray(evidence["same_round_steps"])
    fig, ax = plt.subplots(figsize=(7.4, 3.8), dpi=100)
    ax.plot(seq, evidence["tone"], lw=0.8, color="tab:red",
            label=f"tone: same view, {labels[0]} vs {labels[1]}")  # fmt: skip
    ax.plot(seq[keep], np.asarray(evidence["view_other"])[keep], lw=0.8, color="tab:blue",
            label=f"view: next photo, {labels[1]}")  # fmt: skip
    ax.plot(seq[keep], np.asarray(evidence["view_this"])[keep], lw=0.8, color="tab:gray",
            label=f"view: next photo, {labels[0]}")  # fmt: skip
    ax.set_yscale("log")
    ax.set_xlabel("photo number")
    ax.set_ylabel("Equation 1 distance (grey levels)")
    ax.set_title("Grey-level histogram change: tone (jitter) vs one step of view")
    ax.legend(loc="best", fontsize=7)
    return saved_figure(
        fig,
        out,
        "photometric.png",
        number=None,
        backend="emd",
        shows="per photo, the histogram distance (Equation 1) between the same view in the "
        "two renders (tone alone) and between neighbouring views of one render",
        data={k: evidence[k] for k in ("tone_median", "view_this_median", "view_other_median")},
    )


def versus_summary(
    report: dict[str, Any], other: dict[str, Any], label: str, other_label: str
) -> dict[str, Any]:
    """report.json's ``versus``: this run's and the other's Table 7 figures per backend."""
    keys = ("n_queries", "n1", "n1_n2", "n1_by_pose", "n1_n2_by_pose", "error_median")
    rows = {}
    for name, mine in report["backends"].items():
        theirs = other.get("backends", {}).get(name)
        if theirs is None:
            continue
        rows[name] = {label: {k: mine.get(k) for k in keys},
                      other_label: {k: theirs.get(k) for k in keys}}  # fmt: skip
    return {
        "label": label,
        "other_label": other_label,
        "other_map": other.get("map"),
        "other_photometric": other.get("source_photometric"),
        "backends": rows,
    }


def open_other(other: dict[str, Any]) -> ReferenceMap | None:
    """The other comparison's map, when its folder still holds one."""
    from app.maps.store import open_map

    path = other.get("map_path")
    if not path:
        return None
    try:
        return open_map(Path(path))
    except Exception:  # noqa: BLE001 - the evidence is optional; the tables stand without it
        return None
