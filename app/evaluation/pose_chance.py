"""What chance gives PnP: photos of places the map does not cover, posed against it.

Every pose of such a photo is wrong, so the inliers its PnP solutions reach are the chance
level the pose's inlier floor must clear (``app.localize.pose.estimate``: ``NULL_INLIERS``),
as the place decision's floor clears the two-view chance level
(``app.localize.place.decision``). Each photo goes the way of an upload: described as the
map's photos were, its place recognised, then PnP on recognition's ranked shortlist; both
attempts (the top ``references`` and the top ``retry_references``) are solved with the
inlier floors off, and the most inliers of either solution is the photo's chance count,
whatever the other checks say of it. The service's own verdict (the default floors) is kept
beside it: no photo of another place may get a pose.

A photo has no camera of its own here: it is resized to the width of the map's camera (as
the map's own camera would have taken it: pixel thresholds mean the same) and gets that
camera's focal lengths, with the principal point at its centre. RANSAC's minimal sample
(EPnP, 5 points) always agrees with itself: a photo whose best consensus stays below the 6
a pose needs counts 0 (``pnp_inliers``), the chance level proper being at least 5.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from app.describe.extract import describe_upload, read_gray
from app.localize.place.recognize import recognize
from app.localize.place.settings import recognition_config
from app.localize.pose.estimate import PoseConfig
from app.localize.pose.geometry import map_geometry
from app.localize.pose.step import pose_step
from app.maps.importers.common import IMAGE_SUFFIXES
from app.maps.model import ReferenceMap


@dataclass(frozen=True)
class ChanceRow:
    """One photo of another place: its PnP chance inliers (floors off, both attempts), the
    2D-3D matches of the larger attempt, and the service's verdict (default floors)."""

    photo: str
    pnp_inliers: int
    matches: int
    place_localized: bool
    posed: bool
    pose_reason: str | None


def outside_files(folders: list[Path]) -> list[Path]:
    """Every image under the folders (recursively), in path order."""
    out: list[Path] = []
    for folder in folders:
        if not Path(folder).is_dir():
            raise ValueError(f"--outside {folder}: not a folder")
        out += sorted(
            p for p in Path(folder).rglob("*") if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES
        )
    return out


def as_map_camera(ref_map: ReferenceMap, gray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(the photo resized to the width of the map's shared camera, (4,) fx, fy, cx, cy: that
    camera's focal lengths, the principal point at the resized photo's centre)."""
    shared = map_geometry(ref_map).shared
    if shared is None:
        raise ValueError("the map's references do not share one camera: no camera to lend")
    k, (w, _) = shared
    h = max(1, round(gray.shape[0] * w / gray.shape[1]))
    if gray.shape[1] != w:
        gray = cv2.resize(gray, (w, h), interpolation=cv2.INTER_AREA)
    return gray, np.array([k[0], k[1], (w - 1) / 2.0, (h - 1) / 2.0])


def chance_row(ref_map: ReferenceMap, path: Path, config: PoseConfig, name: str) -> ChanceRow:
    """One photo of another place against the map (module docstring)."""
    gray, intrinsics = as_map_camera(ref_map, read_gray(path))
    rcfg = recognition_config(ref_map)
    query = describe_upload(ref_map, gray, max(rcfg.query_descriptors, config.query_keypoints))
    if len(query.xy) == 0:
        return ChanceRow(name, 0, 0, False, False, "no features")
    rec = recognize(ref_map, query, rcfg)
    ev = rec.evidence
    ranked = ev.reference_ids[rec.order]
    pairs = zip(ev.shortlist, ev.inliers, strict=True)
    verified = {int(ev.reference_ids[i]): int(n) for i, n in pairs}
    most, matches = 0, 0
    for n in dict.fromkeys((config.references, config.retry_references)):
        raw = replace(config, references=n, retry_references=n, min_inliers=6, min_inlier_ratio=0.0)
        geo = pose_step(ref_map, ranked, query, gray.shape, 0, intrinsics, raw, verified)
        if geo.pnp_inliers >= most:
            most, matches = geo.pnp_inliers, geo.n_matches
    service = pose_step(ref_map, ranked, query, gray.shape, 0, intrinsics, config, verified)
    return ChanceRow(
        name, int(most), int(matches), bool(rec.decision.localized), service.pose is not None,
        service.reason,
    )  # fmt: skip


def chance_level(
    ref_map: ReferenceMap,
    files: list[Path],
    config: PoseConfig | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[dict[str, Any], list[ChanceRow]]:
    """({"n_photos", "pnp_inliers_max", "pnp_inliers_p99", "pnp_inliers_median", "posed",
    "place_localized", "floor"}, one row per photo) of photos of other places: the most
    inliers chance reached, how many the service posed (must be 0) and how many place
    recognition took for localized, and the service's inlier floor."""
    cfg = config or PoseConfig()
    rows = []
    for n, path in enumerate(files, 1):
        rows.append(chance_row(ref_map, path, cfg, str(path)))
        if progress is not None:
            progress(n, len(files))
    counts = np.array([r.pnp_inliers for r in rows], np.float64)
    summary: dict[str, Any] = {
        "n_photos": len(rows),
        "pnp_inliers_max": int(counts.max()) if counts.size else None,
        "pnp_inliers_p99": float(np.quantile(counts, 0.99)) if counts.size else None,
        "pnp_inliers_median": float(np.median(counts)) if counts.size else None,
        "posed": int(sum(r.posed for r in rows)),
        "place_localized": int(sum(r.place_localized for r in rows)),
        "floor": cfg.min_inliers,
    }
    return summary, rows
