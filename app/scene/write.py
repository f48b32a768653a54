"""Files of a rendered scene, in the layouts the map importers read.

images/0001.png ...   8-bit BGR photos, 1-based acquisition order
poses.csv             name,label,x,y,z,qw,qx,qy,qz,fx,fy,cx,cy (quaternion of R_cw,
                      camera-to-world; the pinhole intrinsics in pixels: full cameras)
cameras.json          intrinsics and every photo's exact pose
points3D.mat          "points3D": 3 x N float64 (the seed paper's database layout)
observations.mat      "observations": R x 3 x N float64, rows (picture 1..M, x, y) in
                      MATLAB 1-based pixels (x_matlab = x_opencv + 1), unused rows zero;
                      a point seen in more than R photos keeps its R most frontal
                      sightings (then the closest), as an SfM database keeps its most
                      reliable ones, so neighbouring photos share their points
cameras.mat           "cameras": M x 3 float64 camera positions
scene.json            preset, seed, counts, rendering parameters, timing
contact_sheet.png     thumbnails of every ~10th photo
"""

from __future__ import annotations

import csv
import json
import math
import os
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
import scipy.io

from app.scene.config import SceneCamera, SceneConfig, observations_note
from app.scene.geometry import intrinsics

if TYPE_CHECKING:
    from app.scene.render import World

FORMAT_VERSION = 1
INTRINSIC_COLS = ["fx", "fy", "cx", "cy"]
TRUNCATION_RULE = (
    "most reliable sightings first: smallest angle between the viewing ray and the face "
    "normal, then closest camera, then earliest picture; kept rows in picture order"
)


def _atomic_text(path: Path, text: str) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def write_poses_csv(out: Path, cams: list[SceneCamera], K: np.ndarray | None = None) -> None:
    """``poses.csv`` with one row per photo, in acquisition order; with K (3, 3), every row
    also gives the intrinsics fx, fy, cx, cy."""
    k = [] if K is None else [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]
    tmp = out / "poses.csv.tmp"
    with tmp.open("w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(
            ["name", "label", "x", "y", "z", "qw", "qx", "qy", "qz"] + INTRINSIC_COLS[: len(k)]
        )
        for c in cams:
            w.writerow(
                [
                    c.name,
                    c.label,
                    *(repr(float(v)) for v in c.position),
                    *(repr(float(v)) for v in c.qwxyz),
                    *(repr(float(v)) for v in k),
                ]
            )
    os.replace(tmp, out / "poses.csv")


def write_cameras_json(out: Path, config: SceneConfig, cams: list[SceneCamera]) -> None:
    """``cameras.json``: shared pinhole intrinsics and each photo's exact pose."""
    K = intrinsics(config.width, config.height, config.fov_deg)
    doc = {
        "width": config.width,
        "height": config.height,
        "fx": K[0, 0],
        "fy": K[1, 1],
        "cx": K[0, 2],
        "cy": K[1, 2],
        "images": [
            {
                "name": c.name,
                "label": c.label,
                "sequence": c.sequence,
                "round": c.round,
                "azimuth_deg": c.azimuth_deg,
                "position": c.position.tolist(),
                "R_cw": c.R_cw.tolist(),
                "qwxyz": c.qwxyz.tolist(),
            }
            for c in cams
        ],
    }
    _atomic_text(out / "cameras.json", json.dumps(doc, indent=1))


def viewing_angles(
    points: np.ndarray, normals: np.ndarray, centres: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Angle between each sighting's viewing ray and its face normal, and its distance.

    points (O, 3), normals (O, 3) unit, centres (O, 3) camera positions, all float64, one row
    per sighting. Returns (angle (O,) float64 degrees in 0..180, distance (O,) float64).
    """
    ray = centres - points
    distance = np.linalg.norm(ray, axis=1)
    cos = np.einsum("ij,ij->i", ray, normals) / np.maximum(distance, 1e-12)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))), distance


def observation_tensor(
    n_points: int,
    point: np.ndarray,
    seq: np.ndarray,
    xy: np.ndarray,
    max_rows: int,
    angle: np.ndarray,
    distance: np.ndarray,
) -> tuple[np.ndarray, int]:
    """The paper's (max_rows, 3, N) observation matrix and the number of truncated points.

    point (O,) int64 in 0..N-1, seq (O,) int64 picture numbers 1..M, xy (O, 2) float64
    OpenCV pixels, angle (O,) and distance (O,) float64 from ``viewing_angles``. A point
    seen in more than ``max_rows`` photos keeps its ``max_rows`` most reliable sightings,
    as an SfM database would: the most frontal first (smallest angle between the viewing
    ray and the face normal), then the closest, then the earliest picture. The frontal
    views of a point form one contiguous arc of each camera circle, so neighbouring photos
    keep the points they share. Kept rows are in picture order.
    """
    counts = np.bincount(point, minlength=n_points)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    best = np.lexsort((seq, distance, angle, point))  # per point, most reliable first
    rank = np.arange(len(best)) - starts[point[best]]
    kept = best[rank < max_rows]
    kept = kept[np.lexsort((seq[kept], point[kept]))]  # back to picture order per point
    kept_counts = np.minimum(counts, max_rows)
    kept_starts = np.concatenate([[0], np.cumsum(kept_counts)[:-1]]).astype(np.int64)
    row = np.arange(len(kept)) - kept_starts[point[kept]]
    obs = np.zeros((max_rows, 3, n_points), np.float64)
    obs[row, 0, point[kept]] = seq[kept]
    obs[row, 1, point[kept]] = xy[kept, 0] + 1.0  # MATLAB pixels are 1-based
    obs[row, 2, point[kept]] = xy[kept, 1] + 1.0
    return obs, int((counts > max_rows).sum())


def _contact_sheet(out: Path, cams: list[SceneCamera], width: int, height: int) -> None:
    """A grid of thumbnails of every ~10th photo (at most ~48), labelled."""
    step = max(1, math.ceil(len(cams) / 48))
    picks = cams[::step]
    tw = 160
    th = int(round(tw * height / width))
    ncol = 8 if len(picks) > 16 else 4
    nrow = math.ceil(len(picks) / ncol)
    sheet = np.full((nrow * (th + 14), ncol * tw, 3), 255, np.uint8)
    for i, c in enumerate(picks):
        img = cv2.imread(str(out / "images" / c.name), cv2.IMREAD_COLOR)
        if img is None:
            raise OSError(f"could not read back {c.name}; check the disk")
        thumb = cv2.resize(img, (tw, th), interpolation=cv2.INTER_AREA)
        r, q = divmod(i, ncol)
        y, x = r * (th + 14), q * tw
        sheet[y : y + th, x : x + tw] = thumb
        cv2.putText(
            sheet,
            f"{c.sequence} {c.label}",
            (x + 3, y + th + 11),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.33,
            (0, 0, 0),
            1,
            cv2.LINE_AA,
        )
    cv2.imwrite(str(out / "contact_sheet.png"), sheet)


def write_scene(
    out: Path,
    config: SceneConfig,
    seed: int,
    world: World,
    cams: list[SceneCamera],
    results: list[tuple[int, np.ndarray, np.ndarray]],
) -> dict[str, Any]:
    """Write every file but ``scene.json``; returns the counts that go into it.

    results: per photo (sequence, point indices into world.points, (n, 2) pixel xy), in
    acquisition order. Only points seen by at least one photo are written, renumbered.
    """
    write_poses_csv(out, cams, intrinsics(config.width, config.height, config.fov_deg))
    write_cameras_json(out, config, cams)
    point = np.concatenate([r[1] for r in results]).astype(np.int64)
    seq = np.concatenate([np.full(len(r[1]), r[0], np.int64) for r in results])
    xy = np.concatenate([r[2].reshape(-1, 2) for r in results])
    used = np.unique(point)
    renumber = np.full(len(world.points), -1, np.int64)
    renumber[used] = np.arange(len(used))
    normals = np.stack([f.normal for f in world.faces])[world.point_face[point]]
    centres = np.stack([c.position for c in cams])[seq - 1]
    angle, distance = viewing_angles(world.points[point], normals, centres)
    obs, truncated = observation_tensor(
        len(used), renumber[point], seq, xy, config.max_observations, angle, distance
    )
    scipy.io.savemat(out / "points3D.mat", {"points3D": world.points[used].T.copy()})
    scipy.io.savemat(out / "observations.mat", {"observations": obs}, do_compression=True)
    positions = np.stack([c.position for c in cams])
    scipy.io.savemat(out / "cameras.mat", {"cameras": positions})
    _contact_sheet(out, cams, config.width, config.height)
    per_image = [len(r[1]) for r in results]
    return {
        "n_points": int(len(used)),
        "n_points_sampled": int(len(world.points)),
        "n_observations": int(len(point)),
        "n_truncated": int(truncated),
        "observations_per_image": {
            "min": int(min(per_image)),
            "median": float(np.median(per_image)),
            "max": int(max(per_image)),
        },
    }


def write_scene_json(
    out: Path, config: SceneConfig, seed: int, stats: dict[str, Any], timing: dict[str, Any]
) -> None:
    """``scene.json``: what was rendered, how, and how long it took."""
    doc = {
        "format_version": FORMAT_VERSION,
        "preset": config.name,
        "seed": seed,
        "n_images": config.n_images,
        "images_per_round": [r.n_photos for r in config.rounds],
        "photometric": config.photometric,
        **stats,
        "observations_note": observations_note(stats["n_truncated"], config.max_observations),
        "observations_rule": TRUNCATION_RULE,
        "world": "metres, x east, y north, z up; ground plane z = 0",
        "camera": "pinhole, OpenCV axes (x right, y down, z forward), pixel centres at integers",
        "config": asdict(config),
        "timing": timing,
    }
    _atomic_text(out / "scene.json", json.dumps(doc, indent=1))
