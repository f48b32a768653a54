"""COLMAP text and Bundler importers round-trip models written here."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from app.errors import InvalidSource
from app.maps.importers import detect_format, load_source

W, H, F = 80, 60, 70.0


def _f(v: float) -> str:
    return repr(float(v))


def _scene(root: Path, n: int = 3, seed: int = 0):
    rng = np.random.default_rng(seed)
    (root / "images").mkdir(parents=True)
    names = [f"img{i}.png" for i in range(n)]
    for name in names:
        cv2.imwrite(str(root / "images" / name), rng.integers(0, 255, (H, W), dtype=np.uint8))
    R_c2w = Rotation.random(n, random_state=seed).as_matrix()
    centres = rng.uniform(-5, 5, (n, 3))
    pts = rng.normal(size=(6, 3))
    # observations: (point, image, x_opencv, y_opencv)
    obs = [
        (p, i, float(rng.uniform(0, W - 1)), float(rng.uniform(0, H - 1)))
        for p in range(6)
        for i in range(n)
        if (p + i) % 2 == 0
    ]
    return names, R_c2w, centres, pts, obs


def _check(src, names, R_c2w, centres, pts, obs) -> None:
    assert [im.name for im in src.images] == names
    for i, im in enumerate(src.images):
        np.testing.assert_allclose(im.position, centres[i], atol=1e-9)
        w, x, y, z = im.orientation
        np.testing.assert_allclose(
            Rotation.from_quat([x, y, z, w]).as_matrix(), R_c2w[i], atol=1e-9
        )
    np.testing.assert_allclose(src.points3d, pts)
    got = sorted(
        zip(src.obs_point.tolist(), src.obs_image.tolist(), *src.obs_xy.T.tolist(), strict=True)
    )
    np.testing.assert_allclose(np.array(got), np.array(sorted(obs)), atol=1e-4)


def test_colmap_round_trip(tmp_path: Path) -> None:
    names, R_c2w, centres, pts, obs = _scene(tmp_path)
    model = tmp_path / "sparse" / "0"
    model.mkdir(parents=True)
    (model / "cameras.txt").write_text(f"# c\n1 PINHOLE {W} {H} {F} {F + 1} 40.5 30.5\n")
    lines, tracks = ["# images"], {p: [] for p in range(len(pts))}
    for i, name in enumerate(names):
        R = R_c2w[i].T  # world-to-camera
        t = -R @ centres[i]
        x, y, z, w = Rotation.from_matrix(R).as_quat()
        lines.append(f"{i + 10} {w} {x} {y} {z} {_f(t[0])} {_f(t[1])} {_f(t[2])} 1 {name}")
        mine = [o for o in obs if o[1] == i]
        lines.append(" ".join(f"{_f(o[2] + 0.5)} {_f(o[3] + 0.5)} {o[0]}" for o in mine))
        for k, o in enumerate(mine):
            tracks[o[0]].append(f"{i + 10} {k}")
    (model / "images.txt").write_text("\n".join(lines) + "\n")
    pl = [
        f"{p + 100} {_f(x)} {_f(y)} {_f(z)} 1 2 3 0.5 " + " ".join(tracks[p])
        for p, (x, y, z) in enumerate(pts)
    ]
    (model / "points3D.txt").write_text("\n".join(pl) + "\n")
    assert detect_format(tmp_path) == "colmap"
    src = load_source(tmp_path)
    _check(src, names, R_c2w, centres, pts, obs)
    np.testing.assert_allclose(src.images[0].intrinsics, [F, F + 1, 40.0, 30.0])
    (model / "images.txt").write_text("\n".join(lines).replace(names[1], "gone.png") + "\n")
    with pytest.raises(InvalidSource, match=r"images\.txt line 4: image 'gone\.png' not found"):
        load_source(tmp_path)


def test_bundler_round_trip(tmp_path: Path) -> None:
    names, R_c2w, centres, pts, obs = _scene(tmp_path)
    flip = np.diag([1.0, -1.0, -1.0])
    out = ["# Bundle file v0.3", f"{len(names) + 1} {len(pts)}"]
    for i in range(len(names)):
        R = flip @ R_c2w[i].T  # Bundler world-to-camera, camera looking down -z
        t = -R @ centres[i]
        out += [f"{F} 0 0", *(" ".join(map(_f, r)) for r in R), " ".join(map(_f, t))]
    out += ["0 0 0", "1 0 0", "0 1 0", "0 0 1", "0 0 0"]  # an unregistered camera
    for p, xyz in enumerate(pts):
        mine = [o for o in obs if o[0] == p]
        views = " ".join(
            f"{o[1]} 0 {_f(o[2] - (W - 1) / 2)} {_f((H - 1) / 2 - o[3])}" for o in mine
        )
        out += [" ".join(map(_f, xyz)), "255 0 0", f"{len(mine)} {views}"]
    (tmp_path / "bundle.out").write_text("\n".join(out) + "\n")
    cv2.imwrite(str(tmp_path / "images" / "unused.png"), np.zeros((H, W), np.uint8))
    listing = [f"images/{n} 0 {F}" for n in names] + ["images/unused.png"]
    (tmp_path / "list.txt").write_text("\n".join(listing) + "\n")
    assert detect_format(tmp_path) == "bundler"
    src = load_source(tmp_path)
    _check(src, [f"images/{n}" for n in names], R_c2w, centres, pts, obs)
    np.testing.assert_allclose(src.images[0].intrinsics, [F, F, (W - 1) / 2, (H - 1) / 2])
    (tmp_path / "bundle.out").write_text("\n".join(out[:9]) + "\n")
    with pytest.raises(InvalidSource, match=r"bundle\.out: file ends early"):
        load_source(tmp_path)
