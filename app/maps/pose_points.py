"""The map's pose points: 3D points tied to the keypoints that observe them.

These are the points a query's keypoints are matched to for its 6-DoF pose
(``app.localize.pose.estimate``). They are triangulated from the map's own SURF keypoints
(``app.maps.triangulate``), so they are derived data, like the FAISS index: they live in the
base generation (``pose_*`` arrays, checksummed by the manifest) and are written again with
every new base generation, while the SQLite points tables keep the points a source imported
(the ICP-BP backend's salient points). A photo added since the base stores what it
contributed beside its features, in ``features/ID.points.npz``.

A point's descriptor is the renormalised mean of the SURF descriptors of the keypoints that
observe it: as accurate as matching every observation, with fewer rows to search.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.maps.generation import POSE_ARRAYS as ARRAYS
from app.maps.generation import atomic_write_bytes, describe_files, save_array


@dataclass(frozen=True)
class PosePoints:
    """Points (P, 3) float64 with descriptors (P, D) float32 and observations sorted by
    (image id, point): obs_point (O,) int64, obs_image (O,) int64 image ids, obs_kp (O,) int32
    keypoint index of the observing image's features (strongest first, as stored)."""

    xyz: np.ndarray
    descriptors: np.ndarray
    obs_point: np.ndarray
    obs_image: np.ndarray
    obs_kp: np.ndarray

    def __len__(self) -> int:
        return int(self.xyz.shape[0])

    @staticmethod
    def empty(dim: int = 64) -> PosePoints:
        e = np.zeros(0, np.int64)
        return PosePoints(
            np.zeros((0, 3)), np.zeros((0, dim), np.float32), e, e, e.astype(np.int32)
        )

    def observations_of(self, image_id: int) -> tuple[np.ndarray, np.ndarray]:
        """(keypoint indices (n,) int64, point indices (n,) int64) seen by one image."""
        lo, hi = np.searchsorted(self.obs_image, [image_id, image_id + 1])
        return np.asarray(self.obs_kp[lo:hi], np.int64), np.asarray(self.obs_point[lo:hi])

    def seen_by(self, image_ids: np.ndarray) -> np.ndarray:
        """(n,) int64 sorted indices of the points any of the given images observes."""
        parts = [self.observations_of(int(i))[1] for i in np.atleast_1d(image_ids)]
        return np.unique(np.concatenate(parts)) if parts else np.zeros(0, np.int64)

    def observed_count(self) -> np.ndarray:
        """(M', 2) int64 rows (image id, points it observes), ascending by image id."""
        ids, counts = np.unique(self.obs_image, return_counts=True)
        return np.stack([ids, counts], axis=1).astype(np.int64)


def mean_descriptors(obs_point: np.ndarray, obs_desc: np.ndarray, n_points: int) -> np.ndarray:
    """(P, D) float32 renormalised mean of each point's observation descriptors (O, D)."""
    dim = obs_desc.shape[1] if obs_desc.ndim == 2 else 64
    s = np.zeros((n_points, dim), np.float64)
    np.add.at(s, np.asarray(obs_point, np.int64), np.asarray(obs_desc, np.float64))
    s /= np.maximum(np.linalg.norm(s, axis=1, keepdims=True), 1e-12)
    return s.astype(np.float32)


def sort_observations(pp: PosePoints) -> PosePoints:
    """The same points with observations sorted by (image id, point)."""
    order = np.lexsort((pp.obs_point, pp.obs_image))
    return PosePoints(
        np.asarray(pp.xyz, np.float64).reshape(-1, 3),
        np.asarray(pp.descriptors, np.float32),
        np.asarray(pp.obs_point, np.int64)[order],
        np.asarray(pp.obs_image, np.int64)[order],
        np.asarray(pp.obs_kp, np.int32)[order],
    )


def from_arrays(arrays: dict[str, Any], dim: int) -> PosePoints:
    """The pose points of a generation's arrays (none in a map written before they existed)."""
    if not all(k in arrays for k in ARRAYS):
        return PosePoints.empty(dim)
    a = [np.asarray(arrays[k]) for k in ARRAYS]
    return PosePoints(a[0].reshape(-1, 3), a[1].reshape(-1, dim), a[2], a[3], a[4])


def write_arrays(map_dir: Path, gen: str, pp: PosePoints) -> dict[str, dict[str, Any]]:
    """Write the ``pose_*`` arrays into ``map_dir/gen/``; returns their manifest file entries."""
    pp = sort_observations(pp)
    values = (pp.xyz, pp.descriptors, pp.obs_point, pp.obs_image, pp.obs_kp)
    for name, arr in zip(ARRAYS, values, strict=True):
        save_array(Path(map_dir) / gen / f"{name}.npy", arr)
    return describe_files(Path(map_dir), [f"{gen}/{name}.npy" for name in ARRAYS])


def without_images(pp: PosePoints, keep_ids: np.ndarray) -> PosePoints:
    """Only the observations of images in ``keep_ids``; points left unobserved are dropped."""
    keep = np.isin(pp.obs_image, np.asarray(keep_ids, np.int64))
    used, new_point = np.unique(pp.obs_point[keep], return_inverse=True)
    return sort_observations(
        PosePoints(
            pp.xyz[used],
            pp.descriptors[used],
            new_point.astype(np.int64),
            pp.obs_image[keep],
            pp.obs_kp[keep],
        )
    )


# -- photos added since the base generation ------------------------------------------------


@dataclass(frozen=True)
class AddedPart:
    """What one added image contributed: new points (with observations in it and its
    neighbours, obs_point local to ``points``) and observations of base points it extends
    (attach_point (A,) int64 indices of the base generation ``base``, attach_kp (A,) int32)."""

    image_id: int
    base: str
    points: PosePoints
    attach_point: np.ndarray
    attach_kp: np.ndarray


def added_path(map_dir: Path, image_id: int) -> Path:
    return Path(map_dir) / "features" / f"{int(image_id):08d}.points.npz"


def write_added(map_dir: Path, part: AddedPart) -> None:
    """Write (temp + fsync + rename) an added image's part beside its features file."""
    p = part.points
    buf = io.BytesIO()
    np.savez(
        buf,
        base=np.array(part.base),
        xyz=p.xyz,
        descriptors=p.descriptors,
        obs_point=p.obs_point,
        obs_image=p.obs_image,
        obs_kp=p.obs_kp,
        attach_point=part.attach_point,
        attach_kp=part.attach_kp,
    )
    path = added_path(map_dir, part.image_id)
    path.parent.mkdir(exist_ok=True)
    atomic_write_bytes(path, buf.getvalue())


def read_added(map_dir: Path, image_id: int, base: str, dim: int) -> AddedPart | None:
    """An added image's part, or None when it has none (an image added without a camera,
    or a part made against another base generation, or an unreadable file)."""
    path = added_path(map_dir, image_id)
    if not path.is_file():
        return None
    try:
        with np.load(io.BytesIO(path.read_bytes()), allow_pickle=False) as z:
            a = {k: z[k] for k in z.files}
        if str(a["base"]) != base:
            return None
        pts = PosePoints(
            a["xyz"].reshape(-1, 3),
            a["descriptors"].reshape(-1, dim).astype(np.float32),
            a["obs_point"].astype(np.int64),
            a["obs_image"].astype(np.int64),
            a["obs_kp"].astype(np.int32),
        )
        return AddedPart(int(image_id), base, pts, a["attach_point"].astype(np.int64),
                         a["attach_kp"].astype(np.int32))  # fmt: skip
    except (OSError, ValueError, KeyError):
        return None


def assemble(base: PosePoints, parts: list[AddedPart]) -> PosePoints:
    """The base points followed by each added image's new points, observations merged."""
    if not parts:
        return base
    xyz, desc = [base.xyz], [base.descriptors]
    op, oi, ok = [base.obs_point], [base.obs_image], [base.obs_kp]
    n = len(base)
    for part in parts:
        xyz.append(part.points.xyz)
        desc.append(part.points.descriptors)
        op += [part.points.obs_point + n, part.attach_point]
        oi += [part.points.obs_image, np.full(len(part.attach_point), part.image_id, np.int64)]
        ok += [part.points.obs_kp, part.attach_kp]
        n += len(part.points)
    return sort_observations(
        PosePoints(
            np.concatenate(xyz),
            np.concatenate(desc),
            np.concatenate(op),
            np.concatenate(oi),
            np.concatenate(ok),
        )
    )
