"""Shared fixtures: the vendored reference data, the small synthetic scene and its maps, and
seeded synthetic views of random 3D points with known cameras."""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

SURF_REFERENCE = Path(__file__).resolve().parent / "data" / "surf-reference"


@pytest.fixture(scope="session")
def surf_reference() -> Path:
    """OpenCV's own SURF outputs on a few images (tests/data/surf-reference/README.md)."""
    assert SURF_REFERENCE.is_dir(), f"vendored reference data missing at {SURF_REFERENCE}"
    return SURF_REFERENCE


@pytest.fixture(scope="session")
def small_scene_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The small synthetic scene (seed 0), rendered once per session."""
    from app.scene import render_scene

    out = tmp_path_factory.mktemp("small-scene")
    render_scene(out, "small", seed=0)
    return out


@pytest.fixture(scope="session")
def small_scene_flat_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The small scene (seed 0) rendered with the photometric jitter off: the same views,
    noise and blur as ``small_scene_dir``, only the tone of each photo differs."""
    from app.scene import render_scene

    out = tmp_path_factory.mktemp("small-scene-flat")
    render_scene(out, "small", seed=0, photometric={"exposure": 0, "gamma": 0, "white_balance": 0})
    return out


@pytest.fixture(scope="session")
def small_map_dir(small_scene_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A calibrated map of every photo of the small scene, built once per session (read-only)."""
    from app.localize.prepare import prepare_map
    from app.maps.importers import load_source

    out = tmp_path_factory.mktemp("small-map") / "map"
    prepare_map(load_source(small_scene_dir), out)
    return out


@pytest.fixture(scope="session")
def small_scene(small_scene_dir: Path) -> Path:
    """The small synthetic scene (the same render as ``small_scene_dir``)."""
    return small_scene_dir


@pytest.fixture(scope="session")
def small_map(small_scene: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A map of the small scene (paper-mat import, storage only: no calibration); treat as
    read-only, copy to modify."""
    from app.describe.config import ExtractConfig
    from app.maps.build import build_map
    from app.maps.importers import load_source

    out = tmp_path_factory.mktemp("maps") / "small"
    # exact search: removals compact at once (tests rely on it); auto would pick HNSW here
    build_map(
        load_source(small_scene, "paper-mat"), out, ExtractConfig(), workers=2, index_kind="flat"
    )
    return out


@pytest.fixture()
def map_copy(small_map: Path, tmp_path: Path) -> Path:
    """A private copy of the small map that a test may modify."""
    dst = tmp_path / "map"
    shutil.copytree(small_map, dst)
    return dst


@pytest.fixture(scope="session")
def small_even_map_dir(small_scene_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A calibrated map of the small scene's even-numbered photos (odd ones are queries),
    built once per session from the photos' full cameras (read-only)."""
    from app.localize.prepare import prepare_map
    from app.maps.importers import load_source
    from app.maps.model import MapSource

    src = load_source(small_scene_dir)
    even = tuple(im for im in src.images if im.sequence % 2 == 0)
    out = tmp_path_factory.mktemp("small-even") / "map"
    prepare_map(MapSource(images=even, name="small-even"), out)
    return out


@pytest.fixture(scope="session")
def tiny_map_dir(small_scene_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A calibrated map of ten photos of the small scene (sequences 0, 2, ..., 18), quick to
    rebuild (read-only: copy it to write)."""
    from app.localize.prepare import prepare_map
    from app.maps.importers import load_source
    from app.maps.model import MapSource

    src = load_source(small_scene_dir)
    ten = tuple(im for im in src.images if im.sequence % 2 == 0)[:10]
    out = tmp_path_factory.mktemp("tiny-map") / "map"
    prepare_map(MapSource(images=ten, name="tiny"), out)
    return out


@dataclass(frozen=True)
class Views:
    """Seeded synthetic views of random 3D points with known cameras (no images).

    points (P, 3); cams: the cameras; feats[i]: keypoints of view i (xy with 0.3 px noise,
    one unit descriptor per point plus noise, then foreign keypoints); truth[i] (N_i,) the
    point of each keypoint, -1 for a foreign one.
    """

    points: np.ndarray
    K: np.ndarray
    size: tuple[int, int]
    cams: list[Any]
    feats: list[Any]
    truth: list[np.ndarray]
    point_desc: np.ndarray


def look_at(C: np.ndarray, target: np.ndarray) -> np.ndarray:
    """R camera-to-world of a level camera at C looking at target (columns x, y down, z)."""
    z = (target - C) / np.linalg.norm(target - C)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def synthetic_view(
    rng: np.random.Generator, cam: Any, views: Views, n_foreign: int = 300, noise: float = 0.3
) -> tuple[Any, np.ndarray]:
    """(keypoints with xy/descriptors/laplacian, truth (N,)) of one camera of a Views world."""
    from app.maps.cameras import project

    uv, z = project(cam, views.points)
    w, h = views.size
    vis = np.flatnonzero((z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0)
                        & (uv[:, 1] <= h - 1))  # fmt: skip
    xy = np.concatenate([uv[vis] + rng.normal(0, noise, (len(vis), 2)),
                         rng.uniform([0, 0], [w - 1, h - 1], (n_foreign, 2))])  # fmt: skip
    d = np.concatenate([views.point_desc[vis] + rng.normal(0, 0.05, (len(vis), 64)),
                        rng.normal(size=(n_foreign, 64))])  # fmt: skip
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    kp = SimpleNamespace(
        xy=xy.astype(np.float32), descriptors=d.astype(np.float32),
        laplacian=np.ones(len(xy), np.int8),
    )  # fmt: skip
    return kp, np.concatenate([vis, np.full(n_foreign, -1)])


@pytest.fixture(scope="session")
def views() -> Views:
    """Five cameras on a line looking at 3000 points 8-12 m away, 1536x1024, seed 0."""
    from app.maps.cameras import Camera

    rng = np.random.default_rng(0)
    n = 3000
    pts = np.c_[rng.uniform(-6, 6, n), rng.uniform(8, 12, n), rng.uniform(-2, 4, n)]
    desc = rng.normal(size=(n, 64))
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    K = np.array([[1380.0, 0, 767.5], [0, 1380.0, 511.5], [0, 0, 1]])
    cams = []
    for x in (-3.0, -1.5, 0.0, 1.5, 3.0):
        C = np.array([x, 0.0, 1.0])
        cams.append(Camera(K, look_at(C, np.array([0.0, 10.0, 1.0])), C))
    world = Views(pts, K, (1536, 1024), cams, [], [], desc)
    made = [synthetic_view(rng, c, world) for c in cams]
    return Views(pts, K, (1536, 1024), cams, [m[0] for m in made], [m[1] for m in made], desc)


@pytest.fixture()
def make_view(views: Views) -> Any:
    """make_view(cam, n_foreign=300, noise=0.3) -> (keypoints, truth): another view of the
    ``views`` world (seeded per test)."""
    rng = np.random.default_rng(1)

    def make(cam: Any, n_foreign: int = 300, noise: float = 0.3) -> tuple[Any, np.ndarray]:
        return synthetic_view(rng, cam, views, n_foreign, noise)

    return make


@pytest.fixture(scope="session")
def camera_at(views: Views) -> Any:
    """camera_at(centre, target) -> the ``views`` world's camera at a centre looking at a target."""
    from app.maps.cameras import Camera

    def make(C: Any, target: Any) -> Any:
        C, target = np.asarray(C, np.float64), np.asarray(target, np.float64)
        return Camera(views.K, look_at(C, target), C)

    return make


@pytest.fixture(scope="session")
def scene_recording(small_scene_dir: Path) -> Any:
    """scene_recording(n=12, **fields) -> (recording, truth): an ``app.bags.record.Recording``
    of the small scene's first n photos at 10 Hz, as a robot with a camera mounted forward,
    0.2 m ahead of and 0.3 m above its body, would have recorded them: the body's odometry
    (the scene's cameras less the mounting), the camera's intrinsics and its mounting on
    /tf_static; ``fields`` replace any of the Recording's. ``truth`` holds the cameras
    (positions (n, 3), orientations (n, 4), intrinsics (4,))."""
    import csv

    from app.bags.record import Recording
    from app.bags.tf import FORWARD_CAMERA, Rigid
    from app.rotations import matrix_from_quaternion, quaternion_from_matrix

    with open(small_scene_dir / "poses.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    mount = Rigid.of([0.2, 0.0, 0.3], FORWARD_CAMERA)

    def make(n: int = 12, **fields: Any) -> Any:
        sel = rows[:n]
        cam_p = np.array([[float(r[c]) for c in "xyz"] for r in sel])
        cam_q = np.array([[float(r[c]) for c in ("qw", "qx", "qy", "qz")] for r in sel])
        body_p, body_q = [], []
        for p, q in zip(cam_p, cam_q, strict=True):
            Rb = matrix_from_quaternion(q) @ mount.R.T
            body_p.append(p - Rb @ mount.t)
            body_q.append(quaternion_from_matrix(Rb))
        k = np.array([float(sel[0][c]) for c in ("fx", "fy", "cx", "cy")])
        base = dict(
            photos=[small_scene_dir / "images" / r["name"] for r in sel],
            stamps=1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 100_000_000,
            positions=np.array(body_p),
            orientations=np.array(body_q),
            intrinsics=k,
            mounting=mount,
        )
        truth = SimpleNamespace(positions=cam_p, orientations=cam_q, intrinsics=k)
        return Recording(**{**base, **fields}), truth

    return make
