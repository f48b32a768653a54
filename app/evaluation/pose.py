"""Evaluation of the 6-DoF pose: query photos with true cameras against a map.

Every query is localized as the service would (``app.localize.localize`` with the query's own
intrinsics) and compared with its true camera:
- position error |C - C_true| (map units) and rotation error, the angle of R^T R_true
  (degrees), of the PnP pose and of today's retrieval answer (the selected average of the
  top reference positions; its rotation is the best reference's, the only one it has);
- medians and 90th percentiles are over the queries that have an estimate; the shares within
  (0.25 m, 2 deg) and (0.5 m, 5 deg) (the Aachen Day-Night thresholds) are over all queries,
  a query without an estimate counting as a miss;
- place recognition with and without re-ranking by geometric inliers: the share of queries
  whose top reference is one of the two references nearest its true camera;
- the honesty of the pose's covariance: the share of posed queries whose true camera centre
  lies inside the answer's 95 % ellipsoid (squared Mahalanobis distance under the position
  block at most the chi2(3) 95 % quantile, 7.815: ``coverage_95``), and the same for the
  rotation R_true R^T = exp([w]x) under the orientation block (``coverage_95_orientation``).

Protocol of Strecha et al. 2008's scenes: photos with even index form the map, odd ones the
queries, downscaled to 1536x1024 (``python -m app map import-cameras``).
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.describe.extract import read_gray
from app.evaluation.pose_chance import ChanceRow, chance_level
from app.evaluation.pose_report import write_outputs
from app.localize import localize
from app.localize.pose.calibration import CHI2_3_95
from app.localize.pose.covariance import mahalanobis2, rotation_error_vector
from app.localize.pose.estimate import PoseConfig
from app.maps.cameras import camera_of
from app.maps.model import MapSource, ReferenceMap
from app.rotations import matrix_from_quaternion, rotation_angle_deg

THRESHOLDS = {"within_0_25m_2deg": (0.25, 2.0), "within_0_5m_5deg": (0.5, 5.0)}
NEAREST = 2  # a top reference among the query's 2 nearest references counts as recognised


@dataclass(frozen=True)
class QueryRow:
    """One query's outcome; errors are NaN where there is no estimate."""

    name: str
    localized: bool
    pose_reason: str | None
    position_error: float
    rotation_error_deg: float
    inliers: int
    reprojection_px: float
    retrieval_position_error: float
    retrieval_rotation_error_deg: float
    top1: str
    top1_reranked: str
    top1_near: bool
    top1_reranked_near: bool
    query_ms: float
    pose_ms: float
    d2_position: float = float("nan")
    d2_orientation: float = float("nan")


def error_summary(pos: np.ndarray, rot: np.ndarray) -> dict[str, Any]:
    """The error keys of report.json for errors (N,) with NaN for a missing estimate: medians
    and p90 over the finite errors, shares over all (a missing estimate is a miss)."""
    ok = np.isfinite(pos) & np.isfinite(rot)
    n = len(pos)

    def pct(a: np.ndarray, q: float) -> float | None:
        a = a[np.isfinite(a)]  # a map without orientations still has position errors
        return float(np.percentile(a, q)) if a.size else None

    out: dict[str, Any] = {
        "position_error_median": pct(pos, 50),
        "position_error_p90": pct(pos, 90),
        "rotation_error_median_deg": pct(rot, 50),
        "rotation_error_p90_deg": pct(rot, 90),
    }
    for key, (d, a) in THRESHOLDS.items():
        hit = ok & (np.nan_to_num(pos, nan=np.inf) <= d) & (np.nan_to_num(rot, nan=np.inf) <= a)
        out[key] = float(hit.sum() / n) if n else None
    return out


def coverage(d2_position: np.ndarray, d2_orientation: np.ndarray) -> dict[str, Any]:
    """``coverage_95`` and ``coverage_95_orientation``: the share of the posed queries (finite
    d2, (N,)) inside the 95 % ellipsoid of their covariance; None without a posed query."""
    out: dict[str, Any] = {}
    for key, d2 in (("coverage_95", d2_position), ("coverage_95_orientation", d2_orientation)):
        d2 = np.asarray(d2, np.float64)
        posed = d2[~np.isnan(d2)]
        out[key] = float(np.mean(posed <= CHI2_3_95)) if posed.size else None
    return out


def _near(ref_map: ReferenceMap, truth: np.ndarray, image_id: int | None) -> bool:
    if image_id is None:
        return False
    d = np.linalg.norm(np.asarray(ref_map.positions) - truth, axis=1)
    nearest = np.asarray(ref_map.image_ids)[np.argsort(d, kind="stable")[:NEAREST]]
    return int(image_id) in {int(i) for i in nearest}


def evaluate_query(ref_map: ReferenceMap, image: Any, config: PoseConfig, k: int = 4) -> QueryRow:
    """Localize one query photo (a ``SourceImage`` with a full camera) and score it."""
    cam = camera_of(image.intrinsics, image.orientation, image.position)
    if cam is None:
        raise ValueError(f"query {image.name!r} has no full camera (fx,fy,cx,cy and qw..qz)")
    gray = read_gray(Path(image.path))
    t0 = time.perf_counter()
    r = localize(ref_map, gray, k=k, intrinsics=np.asarray(image.intrinsics), pose=config)
    ms = (time.perf_counter() - t0) * 1e3
    nan = float("nan")
    pos_err = rot_err = rms = d2p = d2o = nan
    if r.pose is not None:
        pos_err = float(np.linalg.norm(r.pose.position - cam.C))
        rot_err = rotation_angle_deg(r.pose.R, cam.R)
        rms = float(r.pose.reprojection_px)
        cov = r.pose.covariance
        d2p = mahalanobis2(cam.C - r.pose.position, cov[:3, :3])
        d2o = mahalanobis2(rotation_error_vector(cam.R, r.pose.R), cov[3:, 3:])
    r_pos = r_rot = nan
    top = r.matches[0] if r.matches else None
    if r.estimate is not None and top is not None:
        r_pos = float(np.linalg.norm(r.estimate.position - cam.C))
        if top.orientation is not None:
            r_rot = rotation_angle_deg(matrix_from_quaternion(top.orientation), cam.R)
    reranked = sorted(r.matches, key=lambda m: -(m.inliers if m.inliers is not None else -1))
    top_rr = reranked[0] if reranked else None
    ok = r.localized
    return QueryRow(
        name=image.name,
        localized=ok,
        pose_reason=r.pose_reason,
        position_error=pos_err,
        rotation_error_deg=rot_err,
        inliers=int(r.pose.inliers) if r.pose is not None else 0,
        reprojection_px=rms,
        retrieval_position_error=r_pos,
        retrieval_rotation_error_deg=r_rot,
        top1=top.name if top else "",
        top1_reranked=top_rr.name if top_rr else "",
        top1_near=ok and _near(ref_map, cam.C, top.image_id if top else None),
        top1_reranked_near=ok and _near(ref_map, cam.C, top_rr.image_id if top_rr else None),
        query_ms=ms,
        pose_ms=float(r.timings.pose_ms),
        d2_position=d2p,
        d2_orientation=d2o,
    )


def summarise(rows: list[QueryRow]) -> dict[str, Any]:
    """report.json: the pose's error keys, today's retrieval answer's under "retrieval"."""

    def col(field: str) -> np.ndarray:
        return np.array([getattr(r, field) for r in rows], np.float64)

    n = len(rows)
    report: dict[str, Any] = {
        "n_queries": n,
        "pnp_failed": int(sum(not np.isfinite(r.position_error) for r in rows)),
        **error_summary(col("position_error"), col("rotation_error_deg")),
        "query_ms_median": float(np.median(col("query_ms"))) if n else None,
        "retrieval": error_summary(
            col("retrieval_position_error"), col("retrieval_rotation_error_deg")
        ),
    }
    report["retrieval"]["not_localized"] = int(sum(not r.localized for r in rows))
    report["pose_ms_median"] = float(np.median(col("pose_ms"))) if n else None
    report.update(coverage(col("d2_position"), col("d2_orientation")))
    posed = [r.inliers for r in rows if np.isfinite(r.position_error)]
    report["inliers_median"] = float(np.median(posed)) if posed else None
    report["pose_refusals"] = dict(
        Counter(r.pose_reason or "" for r in rows if not np.isfinite(r.position_error))
    )
    report["recognition"] = {
        "rule": f"the top reference is one of the {NEAREST} references nearest the true camera",
        "top1_votes": float(np.mean([r.top1_near for r in rows])) if n else None,
        "top1_reranked_by_inliers": float(np.mean([r.top1_reranked_near for r in rows]))
        if n
        else None,
    }
    return report


def evaluate_pose(
    ref_map: ReferenceMap,
    queries: MapSource,
    out: Path | str,
    config: PoseConfig | None = None,
    progress: Callable[[int, int], None] | None = None,
    outside: list[Path] | None = None,
) -> dict[str, Any]:
    """Run every query of ``queries`` against ``ref_map`` and write OUT/report.json,
    queries.csv, error_cdf.png and report.md; returns the report.

    outside: photos of places the map does not cover: their PnP chance level
    (``app.evaluation.pose_chance``) goes under the report's ``outside`` and in outside.csv.
    """
    cfg = config or PoseConfig()
    if not queries.images:
        raise ValueError("the query source has no photos")
    rows = []
    for n, image in enumerate(queries.images, 1):
        rows.append(evaluate_query(ref_map, image, cfg))
        if progress is not None:
            progress(n, len(queries.images))
    report = summarise(rows)
    chance_rows: list[ChanceRow] = []
    if outside:
        report["outside"], chance_rows = chance_level(ref_map, outside, cfg)
    report["map"] = {"name": ref_map.name, "images": int(len(ref_map.image_ids))}
    report["pose_config"] = {k: getattr(cfg, k) for k in cfg.__dataclass_fields__}
    report["files"] = write_outputs(Path(out), report, rows, chance_rows)
    return report
