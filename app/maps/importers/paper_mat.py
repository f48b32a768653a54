"""Importer: the seed paper's MATLAB database (Yasin et al., section on the image database).

Files in ``DIR``: ``points3D.mat`` (var ``points3D``, 3 x N world points), ``observations.mat``
(var ``observations``, 102 x 3 x N: for each point up to 102 rows of picture number 1..M and
pixel x, y in MATLAB's 1-based convention; all-zero rows unused), ``cameras.mat`` (var
``cameras``, M x 3 camera positions), and the photos numbered 1..M in acquisition order in
``DIR/images`` (file stems are the numbers, e.g. 0001.png). When ``poses.csv`` or
``cameras.json`` is beside them, labels, orientations and intrinsics are taken from there.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import scipy.io

from app.errors import InvalidSource
from app.maps.importers.common import IMAGE_SUFFIXES, image_dir, read_cameras_json
from app.maps.model import MapSource, SourceImage

PAPER_ROUNDS = (364, 114)  # photos per round in the paper: 1-degree and 3-degree circles


def _var(path: Path, name: str) -> np.ndarray:
    if not path.is_file():
        raise InvalidSource(f"{path}: file not found (paper-mat sources need it)")
    try:
        data = scipy.io.loadmat(path)
    except (ValueError, OSError, TypeError) as exc:
        raise InvalidSource(f"{path}: not a readable MATLAB file ({exc})") from exc
    if name not in data:
        found = [k for k in data if not k.startswith("__")]
        raise InvalidSource(f"{path}: variable {name!r} not found (has {found})")
    arr = np.asarray(data[name])
    if not np.issubdtype(arr.dtype, np.number):
        raise InvalidSource(f"{path}: variable {name!r} is not numeric ({arr.dtype})")
    return arr.astype(np.float64)


def numbered_images(folder: Path, m: int) -> list[Path]:
    """Photo paths for picture numbers 1..m (by the number in the file stem)."""
    by_number: dict[int, Path] = {}
    for p in sorted(folder.iterdir()):
        if p.suffix.lower() in IMAGE_SUFFIXES and p.stem.isdigit():
            by_number.setdefault(int(p.stem), p)
    missing = [i for i in range(1, m + 1) if i not in by_number]
    if missing:
        raise InvalidSource(
            f"{folder}: no image for picture number(s) {missing[:5]} of 1..{m} "
            "(files must be named by number, e.g. 0001.png)"
        )
    return [by_number[i] for i in range(1, m + 1)]


def parse_observations(obs: np.ndarray, m: int, where: str) -> tuple[np.ndarray, ...]:
    """(obs_point, obs_image 0-based, obs_xy OpenCV pixels) of a 102 x 3 x N array."""
    if obs.ndim == 2:
        obs = obs[:, :, None]
    if obs.ndim != 3 or obs.shape[1] != 3:
        raise InvalidSource(f"{where}: expected a K x 3 x N array, got shape {obs.shape}")
    pic = obs[:, 0, :]
    rows, pts = np.nonzero(pic)  # zero rows are unused
    order = np.lexsort((rows, pts))
    rows, pts = rows[order], pts[order]
    numbers = pic[rows, pts]
    bad = (numbers < 1) | (numbers > m) | (numbers != np.round(numbers))
    if bad.any():
        j = int(np.argmax(bad))
        raise InvalidSource(
            f"{where}: point {pts[j] + 1} row {rows[j] + 1} names picture {numbers[j]:g}, "
            f"outside 1..{m}"
        )
    xy = np.stack([obs[rows, 1, pts], obs[rows, 2, pts]], axis=1) - 1.0  # MATLAB 1-based
    return pts.astype(np.int64), (numbers - 1).astype(np.int64), xy.astype(np.float32)


def load(root: Path | str) -> MapSource:
    """Read a paper-mat source (see module docstring)."""
    root = Path(root)
    if not root.is_dir():
        raise InvalidSource(f"{root}: source folder not found")
    cams = _var(root / "cameras.mat", "cameras")
    if cams.ndim != 2 or 3 not in cams.shape:
        raise InvalidSource(f"{root / 'cameras.mat'}: expected M x 3 positions, got {cams.shape}")
    if cams.shape[1] != 3:
        cams = cams.T
    m = len(cams)
    if not np.all(np.isfinite(cams)):
        raise InvalidSource(f"{root / 'cameras.mat'}: positions contain NaN or infinity")
    pts = _var(root / "points3D.mat", "points3D")
    if pts.ndim != 2 or pts.shape[0] != 3:
        raise InvalidSource(f"{root / 'points3D.mat'}: expected 3 x N, got shape {pts.shape}")
    obs = _var(root / "observations.mat", "observations")
    obs_point, obs_image, obs_xy = parse_observations(obs, m, str(root / "observations.mat"))
    if len(obs_point) and obs_point.max() >= pts.shape[1]:
        raise InvalidSource(f"{root / 'observations.mat'}: more points than points3D.mat has")
    paths = numbered_images(image_dir(root), m)
    k, per = read_cameras_json(root)
    extra = _csv_extras(root, m)
    images = []
    for i, path in enumerate(paths):
        info = per.get(path.name, {})
        label, q = extra[i] if extra else ("", None)
        rnd = int(info.get("round", 0)) or (
            (1 if i < PAPER_ROUNDS[0] else 2) if m == sum(PAPER_ROUNDS) else 0
        )
        images.append(
            SourceImage(
                name=path.name,
                path=path,
                position=cams[i].copy(),
                label=label or info.get("label", ""),
                orientation=q,
                intrinsics=None if k is None else k.copy(),
                sequence=i + 1,
                round=rnd,
            )
        )
    return MapSource(
        images=tuple(images),
        points3d=pts.T.copy(),
        obs_point=obs_point,
        obs_image=obs_image,
        obs_xy=obs_xy,
        name=root.name,
    )


def _csv_extras(root: Path, m: int) -> list[tuple[str, np.ndarray | None]] | None:
    """(label, orientation) per picture from a ``poses.csv`` with exactly m rows, if any."""
    if not (root / "poses.csv").is_file():
        return None
    from app.maps.importers.csv_folder import QUAT, read_poses

    rows = read_poses(root / "poses.csv")
    if len(rows) != m:
        return None
    out = []
    for r in rows:
        q = None
        try:
            if all(r.get(c) for c in QUAT):
                q = np.array([float(r[c]) for c in QUAT])
                q = q / np.linalg.norm(q)
        except ValueError:
            q = None
        out.append((r.get("label", ""), q))
    return out
