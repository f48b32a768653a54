"""The synthetic church scene: layout, poses against projections, occlusion, determinism."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import scipy.io

from app.cli import main as cli_main
from app.scene import PRESETS, get_preset, render_scene, scene_cameras
from app.scene.geometry import church_faces, intrinsics, look_at
from app.scene.render import build_world, render_view, visible_points
from app.scene.write import observation_tensor, viewing_angles


@pytest.fixture(scope="module")
def small(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("scene") / "small"
    summary = render_scene(out, "small", seed=0, workers=2)
    assert summary.n_images == 60
    return out


def _read(path: Path, flags: int = cv2.IMREAD_COLOR) -> np.ndarray:
    img = cv2.imread(str(path), flags)
    assert img is not None, f"cannot read {path}"
    return img


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def test_unknown_preset_lists_the_names(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="paper.*small"):
        render_scene(tmp_path / "x", "huge")
    with pytest.raises(ValueError, match="paper"):
        get_preset("")
    with pytest.raises(ValueError, match="non-negative"):
        render_scene(tmp_path / "y", "small", seed=-1)
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_paper_preset_numbering_and_steps() -> None:
    cfg = PRESETS["paper"]
    cams = scene_cameras(cfg)
    assert (cfg.width, cfg.height) == (640, 480)
    assert len(cams) == 478
    assert [c.sequence for c in cams] == list(range(1, 479))
    assert cams[0].name == "0001.png" and cams[-1].name == "0478.png"
    r1 = [c for c in cams if c.round == 1]
    r2 = [c for c in cams if c.round == 2]
    assert len(r1) == 364 and len(r2) == 114
    assert all(c.round == 1 for c in cams[:364])
    np.testing.assert_allclose(np.diff([c.azimuth_deg for c in r1]), 1.0)
    np.testing.assert_allclose(np.diff([c.azimuth_deg for c in r2]), 3.0)
    centre = np.array([*cfg.centre, 0.0])
    radius = [np.linalg.norm((c.position - centre)[:2]) for c in cams]
    heights = [c.position[2] for c in cams]
    assert np.ptp(radius[:364]) < 1e-9 and np.ptp(radius[364:]) < 1e-9
    assert abs(radius[0] - radius[-1]) > 5 and abs(heights[0] - heights[-1]) > 1
    assert len({c.label for c in cams}) == 478
    for c in cams[::37]:  # every camera looks at the building's axis, level, slightly up
        fwd = c.R_cw[:, 2]
        to_centre = (centre - c.position)[:2]
        cos = fwd[:2] @ to_centre / np.linalg.norm(fwd[:2]) / np.linalg.norm(to_centre)
        assert cos > 1 - 1e-9 and fwd[2] > 0
        assert abs(c.R_cw[2, 0]) < 1e-9  # no roll: the x axis stays horizontal
        np.testing.assert_allclose(c.R_cw.T @ c.R_cw, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(_quat_to_matrix(c.qwxyz), c.R_cw, atol=1e-12)


def test_layout_and_shapes(small: Path) -> None:
    names = sorted(p.name for p in (small / "images").glob("*.png"))
    assert names == [f"{i:04d}.png" for i in range(1, 61)]
    img = _read(small / "images" / "0001.png", cv2.IMREAD_UNCHANGED)
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8
    with (small / "poses.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    intrinsic_cols = ["fx", "fy", "cx", "cy"]
    assert list(rows[0]) == [
        "name",
        "label",
        "x",
        "y",
        "z",
        "qw",
        "qx",
        "qy",
        "qz",
        *intrinsic_cols,
    ]
    assert [r["name"] for r in rows] == names
    assert rows[0]["label"] == "r1-030deg" and rows[1]["label"] == "r1-031.5deg"
    assert rows[40]["label"] == "r2-030deg"
    cams = json.loads((small / "cameras.json").read_text())
    assert {"width", "height", "fx", "fy", "cx", "cy", "images"} <= set(cams)
    assert (cams["width"], cams["height"]) == (320, 240)
    assert [c["sequence"] for c in cams["images"]] == list(range(1, 61))
    for r in rows:  # every photo's full camera: the rendering intrinsics
        assert [float(r[c]) for c in intrinsic_cols] == [cams[c] for c in intrinsic_cols]
    pos_csv = np.array([[float(r[k]) for k in "xyz"] for r in rows])
    q_csv = np.array([[float(r[k]) for k in ("qw", "qx", "qy", "qz")] for r in rows])
    pos_json = np.array([c["position"] for c in cams["images"]])
    np.testing.assert_array_equal(pos_csv, pos_json)
    for q, c in zip(q_csv, cams["images"], strict=True):
        np.testing.assert_allclose(_quat_to_matrix(q), np.array(c["R_cw"]), atol=1e-12)
    cam_mat = scipy.io.loadmat(small / "cameras.mat")["cameras"]
    assert cam_mat.shape == (60, 3)
    np.testing.assert_array_equal(cam_mat, pos_json)
    pts = scipy.io.loadmat(small / "points3D.mat")["points3D"]
    obs = scipy.io.loadmat(small / "observations.mat")["observations"]
    assert pts.shape[0] == 3 and pts.dtype == np.float64 and pts.shape[1] > 1000
    assert obs.shape == (102, 3, pts.shape[1]) and obs.dtype == np.float64
    meta = json.loads((small / "scene.json").read_text())
    assert meta["preset"] == "small" and meta["seed"] == 0 and meta["n_images"] == 60
    assert meta["n_points"] == pts.shape[1]
    assert meta["n_observations"] == int((obs[:, 0, :] > 0).sum())  # no point exceeds 102
    assert (obs[:, 0, :] > 0).any(axis=0).all()  # every written point is seen at least once
    assert _read(small / "contact_sheet.png").shape[1] >= 640


def test_observations_equal_projections_of_written_poses(small: Path) -> None:
    cams = json.loads((small / "cameras.json").read_text())
    K = np.array([[cams["fx"], 0, cams["cx"]], [0, cams["fy"], cams["cy"]], [0, 0, 1]])
    pts = scipy.io.loadmat(small / "points3D.mat")["points3D"].T
    obs = scipy.io.loadmat(small / "observations.mat")["observations"]
    r, n = np.nonzero(obs[:, 0, :])
    pic = obs[r, 0, n].astype(int)
    xy = obs[r, 1:, n] - 1.0  # back to OpenCV pixels
    R = np.array([cams["images"][i - 1]["R_cw"] for i in pic])
    C = np.array([cams["images"][i - 1]["position"] for i in pic])
    Xc = np.einsum("nji,nj->ni", R, pts[n] - C)  # R_cw^T (X - C)
    assert (Xc[:, 2] > 0).all()
    proj = (K @ (Xc / Xc[:, 2:]).T).T[:, :2]
    assert len(proj) > 10_000
    assert np.abs(proj - xy).max() < 0.5
    assert (xy >= -0.5).all() and (xy[:, 0] < 319.5).all() and (xy[:, 1] < 239.5).all()


def test_neighbouring_photos_share_most_points(small: Path) -> None:
    obs = scipy.io.loadmat(small / "observations.mat")["observations"]
    seen = np.zeros((61, obs.shape[2]), bool)
    r, n = np.nonzero(obs[:, 0, :])
    seen[obs[r, 0, n].astype(int), n] = True
    for k in (1, 20, 41):
        shared = (seen[k] & seen[k + 1]).sum() / seen[k].sum()
        assert shared > 0.85, (k, shared)
    assert (seen[1] & seen[40]).sum() < 0.85 * seen[1].sum()  # 58 degrees apart


def _ray_hits_other_face(faces: list, C: np.ndarray, P: np.ndarray, own: int) -> bool:
    """True when the segment C -> P crosses a face other than ``own`` before reaching P."""
    for j, f in enumerate(faces):
        if j == own:
            continue
        denom = f.normal @ (P - C)
        if abs(denom) < 1e-12:
            continue
        t = f.normal @ (f.origin - C) / denom
        if not 0 < t < 0.999:
            continue
        hit = C + t * (P - C) - f.origin
        poly = f.plane_coords().astype(np.float32)
        if cv2.pointPolygonTest(poly, (float(hit @ f.u), float(hit @ f.v)), False) >= 0:
            return True
    return False


def test_occlusion_hides_points_behind_other_faces() -> None:
    faces = church_faces()
    world = build_world(faces, seed=0, res=8.0, density=0.3)
    K = intrinsics(320, 240, 60.0)
    C = np.array([-2.5 + 45 * np.cos(np.radians(200)), -2 + 45 * np.sin(np.radians(200)), 1.6])
    R = look_at(C, np.array([-2.5, -2.0, 9.0]))
    _, fid = render_view(world, K, R, C, 320, 240)
    idx, _ = visible_points(world, K, R, C, fid)
    Xc = (world.points - C) @ R
    xy = Xc[:, :2] / Xc[:, 2:] * K[0, 0] + K[:2, 2]
    normals = np.stack([f.normal for f in faces])[world.point_face]
    cand = (Xc[:, 2] > 0) & (np.einsum("ij,ij->i", normals, C - world.points) > 0)
    cand &= (xy[:, 0] > 1) & (xy[:, 0] < 318) & (xy[:, 1] > 1) & (xy[:, 1] < 238)
    visible = np.zeros(len(world.points), bool)
    visible[idx] = True
    hidden = np.flatnonzero(cand & ~visible)
    shown = np.flatnonzero(cand & visible)
    assert len(hidden) >= 20 and len(shown) >= 200
    occluded = [
        _ray_hits_other_face(faces, C, world.points[i], world.point_face[i]) for i in hidden
    ]
    clear = [
        not _ray_hits_other_face(faces, C, world.points[i], world.point_face[i]) for i in shown
    ]
    # the id buffer works at pixel precision: points near an occluding edge may disagree
    assert np.mean(occluded) > 0.9 and np.mean(clear) > 0.98


def test_same_seed_same_bytes_and_other_seed_differs(small: Path, tmp_path: Path) -> None:
    again = tmp_path / "again"
    render_scene(again, "small", seed=0, workers=1)
    for i in range(1, 61):
        name = f"images/{i:04d}.png"
        assert (small / name).read_bytes() == (again / name).read_bytes(), name
    for name in ("poses.csv", "cameras.json"):
        assert (small / name).read_bytes() == (again / name).read_bytes()
    for name, var in (("points3D.mat", "points3D"), ("observations.mat", "observations")):
        a = scipy.io.loadmat(small / name)[var]
        np.testing.assert_array_equal(a, scipy.io.loadmat(again / name)[var])
    w0 = build_world(church_faces()[:3], seed=0, res=8.0, density=0.5)
    w1 = build_world(church_faces()[:3], seed=1, res=8.0, density=0.5)
    assert not np.array_equal(w0.pyramids[0][0], w1.pyramids[0][0])


def test_truncation_keeps_the_most_frontal_sightings() -> None:
    seq = np.concatenate([np.arange(1, 151), [7, 3, 5]])
    point = np.concatenate([np.zeros(150, np.int64), [1, 1, 1]])
    xy = np.stack([seq * 1.0, seq * 2.0], axis=1)
    angle = np.abs(seq - 60.0)  # point 0 faces photo 60 squarely
    distance = np.zeros(len(seq))
    distance[:150] = np.where(seq[:150] < 60, 1.0, 2.0)  # breaks ties: the closer side
    obs, truncated = observation_tensor(2, point, seq, xy, 102, angle, distance)
    assert truncated == 1 and obs.shape == (102, 3, 2)
    np.testing.assert_array_equal(obs[:, 0, 0], np.arange(9, 111))  # 60 +- 51, the near 9
    np.testing.assert_array_equal(obs[:, 1, 0], np.arange(9, 111) + 1.0)  # MATLAB: x + 1
    np.testing.assert_array_equal(obs[:3, 0, 1], [3, 5, 7])  # untruncated: picture order
    np.testing.assert_array_equal(obs[:3, 1, 1], [4, 6, 8])
    assert not obs[3:, :, 1].any()
    again, _ = observation_tensor(
        2, point[::-1], seq[::-1], xy[::-1], 102, angle[::-1], distance[::-1]
    )
    np.testing.assert_array_equal(again, obs)  # independent of the input order


def _shared(obs: np.ndarray, a: int, b: int) -> int:
    """Points whose kept sightings include both pictures a and b."""
    pic = obs[:, 0, :]
    return int(((pic == a).any(axis=0) & (pic == b).any(axis=0)).sum())


def test_truncation_keeps_neighbours_sharing_points() -> None:
    """Photos on a circle 1 degree apart around a wall of points, each seen by 200 photos:
    after the cap, consecutive photos share at least as many points as photos 2 apart."""
    rng = np.random.default_rng(0)
    n_photos, n_points, span = 360, 300, 200
    az = np.radians(np.arange(n_photos))
    centres = np.stack([45 * np.cos(az), 45 * np.sin(az), np.full(n_photos, 1.6)], axis=1)
    facing = rng.integers(0, n_photos, n_points)  # the photo each point's face looks at
    offsets = np.arange(-(span // 2), span - span // 2)
    seq = ((facing[:, None] + offsets[None]) % n_photos + 1).ravel()
    point = np.repeat(np.arange(n_points), span)
    normals = np.stack([np.cos(az[facing]), np.sin(az[facing]), np.zeros(n_points)], axis=1)
    xyz = rng.uniform(-5, 5, (n_points, 3)) * [1, 1, 0] + [0, 0, 5]
    angle, distance = viewing_angles(xyz[point], normals[point], centres[seq - 1])
    xy = rng.uniform(0, 640, (len(seq), 2))
    obs, truncated = observation_tensor(n_points, point, seq, xy, 102, angle, distance)
    assert truncated == n_points
    assert (obs[:, 0, :] > 0).sum(axis=0).max() == 102
    for i in range(1, n_photos - 2, 7):
        assert _shared(obs, i, i + 1) >= _shared(obs, i, i + 2) > 0, i


def test_surf_finds_hundreds_of_keypoints(small: Path) -> None:
    from app.features import detect_and_describe

    for name in ("0001.png", "0030.png", "0055.png"):
        feats = detect_and_describe(_read(small / "images" / name))
        assert len(feats.xy) >= 200, name


def test_cli_refuses_a_folder_of_other_files(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    (tmp_path / "notes.txt").write_text("keep me")
    code = cli_main(["scene", "render", "--out", str(tmp_path), "--preset", "small", "--quiet"])
    assert code == 2
    assert "notes.txt" in capsys.readouterr().out
    assert (tmp_path / "notes.txt").read_text() == "keep me"


def test_importers_read_the_scene(small: Path) -> None:
    from app.maps.importers import load_source

    cams = json.loads((small / "cameras.json").read_text())
    pos = np.array([c["position"] for c in cams["images"]])
    obs = scipy.io.loadmat(small / "observations.mat")["observations"]
    for fmt in ("csv", "paper-mat"):
        source = load_source(small, fmt)
        assert [im.name for im in source.images] == [f"{i:04d}.png" for i in range(1, 61)]
        np.testing.assert_allclose([im.position for im in source.images], pos)
    assert source.obs_point is not None and len(source.obs_point) == (obs[:, 0, :] > 0).sum()


def test_an_earlier_scene_is_replaced_not_mixed(tmp_path: Path) -> None:
    from app.scene.driver import _prepare_out

    (tmp_path / "images").mkdir()
    (tmp_path / "images" / "0999.png").write_bytes(b"old")
    (tmp_path / "scene.json").write_text("{}")
    images = _prepare_out(tmp_path)
    assert images == tmp_path / "images" and not any(images.iterdir())
    assert not (tmp_path / "scene.json").exists()  # absent until the new scene is complete


def test_grey_photos_are_the_grey_surf_reads_from_the_colour_ones(
    small_scene_dir: Path, tmp_path: Path
) -> None:
    from app.features import to_gray

    render_scene(tmp_path, "small", seed=0, gray=True)
    for name in ("0001.png", "0030.png", "0060.png"):
        grey = cv2.imread(str(tmp_path / "images" / name), cv2.IMREAD_UNCHANGED)
        colour = cv2.imread(str(small_scene_dir / "images" / name), cv2.IMREAD_UNCHANGED)
        assert grey.ndim == 2 and colour.ndim == 3
        np.testing.assert_array_equal(grey, to_gray(colour))
    size = sum(p.stat().st_size for p in (tmp_path / "images").iterdir())
    assert size < 0.5 * sum(p.stat().st_size for p in (small_scene_dir / "images").iterdir())


def test_the_sightings_note_says_what_observations_mat_keeps(small: Path) -> None:
    from app.scene.config import observations_note

    assert observations_note(0, 102) == (
        "no point was seen in more than 102 photos: observations.mat keeps every sighting"
    )
    assert observations_note(1, 102).startswith("1 point was seen in more than 102 photos")
    assert observations_note(7, 102).endswith("observations.mat keeps 102 sightings of each")
    meta = json.loads((small / "scene.json").read_text())
    assert meta["observations_note"] == observations_note(meta["n_truncated"], 102)
