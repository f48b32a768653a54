"""Where the map has 3D points and the photo a camera, the metric pose decides: a photo that
place recognition refuses is localized by a verified pose; photos of other places are not."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.localize import localize
from app.localize.place.settings import recognition_config
from app.localize.pose.calibration import calibrate_pose, inflation_of
from app.localize.pose.estimate import PoseConfig
from app.localize.pose.geometry import map_geometry
from app.maps.calibration_meta import MapCalibration
from app.maps.cameras import camera_of
from app.maps.importers import load_source
from app.maps.store import open_map

QUERIES = (5, 13, 21)  # odd photos of round 1


@pytest.fixture(scope="module")
def scene(small_scene_dir: Path) -> dict[int, object]:
    return {im.sequence: im for im in load_source(small_scene_dir).images}


def _gray(im: object) -> np.ndarray:
    gray = cv2.imread(str(im.path), cv2.IMREAD_GRAYSCALE)  # type: ignore[attr-defined]
    assert gray is not None
    return gray


def _strict(m: object) -> object:
    """Recognition that asks more two-view inliers than any photo here has: it refuses all."""
    cfg = recognition_config(m)  # type: ignore[arg-type]
    decision = replace(cfg.decision, min_inliers=5000, sure_inliers=6000)
    return replace(cfg, decision=decision)


def test_a_verified_pose_localizes_what_recognition_refuses(
    small_even_map_dir: Path, scene: dict
) -> None:
    m = open_map(small_even_map_dir)
    strict = _strict(m)
    for seq in QUERIES:
        im = scene[seq]
        gray = _gray(im)
        k = np.asarray(im.intrinsics)
        # without the pose, recognition's refusal stands
        plain = localize(m, gray, intrinsics=k, recognition=strict, with_pose=False)
        assert not plain.localized and "no reference verified" in (plain.reason or "")
        r = localize(m, gray, intrinsics=k, recognition=strict)
        assert r.localized and r.reason is None, r.pose_reason
        assert r.pose is not None and r.pose_reason is None
        cam = camera_of(im.intrinsics, im.orientation, im.position)
        assert np.linalg.norm(r.pose.position - cam.C) < 0.4
        # the matches as a localized answer has them: recognition's order, PnP inliers
        assert [mm.image_id for mm in r.matches] == [mm.image_id for mm in plain.matches]
        assert all(mm.inliers is not None for mm in r.matches)
        # the estimate is the selected average of the matches, as in every localized answer
        assert r.estimate is not None
        assert r.estimate.method == ("best" if r.estimate.n == 1 else f"mean_top{r.estimate.n}")
        top = np.stack([mm.position for mm in r.matches[: r.estimate.n]]).mean(axis=0)
        np.testing.assert_allclose(r.estimate.position, top)
        assert r.timings.pose_ms > 0


def test_two_rounds_of_one_facade_are_no_ambiguity_for_the_pose(
    small_even_map_dir: Path, scene: dict
) -> None:
    """Photo 57 (round 2, 56 m out) sees the facade a round-1 reference 11.7 m away sees
    too: recognition calls it ambiguous, the map's 3D points confirm its pose."""
    m = open_map(small_even_map_dir)
    im = scene[57]
    k = np.asarray(im.intrinsics)
    plain = localize(m, _gray(im), intrinsics=k, with_pose=False)
    assert not plain.localized and (plain.reason or "").startswith("ambiguous")
    r = localize(m, _gray(im), intrinsics=k)
    assert r.localized and r.reason is None and r.pose is not None
    cam = camera_of(im.intrinsics, im.orientation, im.position)
    assert np.linalg.norm(r.pose.position - cam.C) < 0.4 and r.pose.inliers >= 30


def test_a_refused_pose_keeps_the_refusal_and_says_both(
    small_even_map_dir: Path, scene: dict
) -> None:
    m = open_map(small_even_map_dir)
    im = scene[QUERIES[0]]
    k = np.asarray(im.intrinsics)
    # a floor no pose of this 320x240 scene reaches: recognition's refusal stands
    high = PoseConfig(min_inliers=5000)
    r = localize(m, _gray(im), intrinsics=k, recognition=_strict(m), pose=high)
    assert not r.localized and r.pose is None and r.estimate is None
    why = r.pose_reason or ""
    assert why.startswith("not localized: no reference verified")
    assert "no pose either: too few" in why
    # no camera for the photo (another aspect ratio): said as well
    wide = cv2.resize(_gray(im), (400, 240))
    r = localize(m, wide, recognition=_strict(m))
    assert not r.localized and "aspect ratio" in (r.pose_reason or "")


def test_photos_of_other_places_get_no_pose(small_even_map_dir: Path, surf_reference: Path) -> None:
    """OpenCV's sample photos (graffiti, a Leuven facade, aerial, a box...) at the map's
    size with the map's camera, and noise: recognition refuses them and no pose is found."""
    m = open_map(small_even_map_dir)
    photos = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in
              sorted((surf_reference / "images").glob("*.png"))]  # fmt: skip
    photos = [cv2.resize(g, (320, 240), interpolation=cv2.INTER_AREA) for g in photos]
    photos.append(np.random.default_rng(0).integers(0, 255, (240, 320), dtype=np.uint8))
    assert len(photos) >= 8
    for gray in photos:
        r = localize(m, gray)
        assert not r.localized and r.pose is None, r.pose_reason
        assert (r.pose_reason or "").startswith("not localized")


def test_the_map_calibrates_its_covariance_inflation(small_even_map_dir: Path) -> None:
    m = open_map(small_even_map_dir)
    stored = MapCalibration.of(m.meta)
    assert stored.pose_inflation is not None
    assert stored.pose_inflation == map_geometry(m).inflation
    cal = calibrate_pose(m)
    assert cal["n_posed"] >= 10 and cal["protocol"] == "leave-one-out"
    c = cal["inflation_per_inlier"]
    assert (c["position"], c["orientation"]) == pytest.approx(stored.pose_inflation)
    # the calibrated inflation brings the held-out photos' 95 % coverage up to about 95 %
    assert cal["coverage_95"]["position"] >= cal["coverage_95_raw"]["position"]
    assert 0.85 <= cal["coverage_95"]["position"] <= 1.0
    assert 0.85 <= cal["coverage_95"]["orientation"] <= 1.0


def test_inflation_per_inlier_hand_checked() -> None:
    from scipy.stats import chi2

    n = np.array([100.0, 100.0, 100.0, 100.0])
    # squared distances 4x what chi2(3) gives at its mean: c with 1 + 100 c = scale
    d2 = np.full(4, 4.0 * 3.0)
    c = inflation_of(n, d2)
    scale = d2.sum() / chi2.ppf(0.2, 12)
    assert 1.0 + 100.0 * c == pytest.approx(scale, rel=1e-6)
    assert inflation_of(n, np.full(4, 0.5)) == 0.0  # honest already: never shrunk
    assert np.isnan(inflation_of(n[:0], d2[:0]))
