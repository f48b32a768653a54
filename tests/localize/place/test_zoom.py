"""The zoom between a query and a reference: which reference of a place was taken at its spot."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from app.describe.extract import describe_upload
from app.localize.place.recognize import recognize
from app.localize.place.zoom import along_route, log_spread_zoom, log_zoom
from app.maps.store import open_map

STEP = 0.92  # each step forward narrows the view of the wall to 92 % of its width


def test_log_zoom_is_the_median_log_size_ratio_with_its_error() -> None:
    rng = np.random.default_rng(1)
    ref = rng.uniform(2, 20, 400)
    query = ref * 1.25 * np.exp(rng.normal(0, 0.1, 400))
    query[:40] = rng.uniform(2, 20, 40)  # a tenth of the inliers disagree: the median holds
    med, se = log_zoom(query, ref)
    assert med == pytest.approx(np.log(1.25), abs=0.03)
    assert 0 < se < 0.02
    _, se_few = log_zoom(query[40:50], ref[40:50])
    assert se_few > 4 * se  # ten inliers say less than four hundred
    assert all(np.isnan(log_zoom(np.zeros(3), np.ones(3))))


def _route(zoom_at: float, n: int = 9) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions along x, and the zoom of a query taken at ``zoom_at`` (0.08 per metre)."""
    x = np.arange(n, dtype=np.float64)
    pos = np.stack([x, np.zeros(n), np.zeros(n)], axis=1)
    return pos, 0.08 * (zoom_at - x), np.full(n, 0.02)


def test_along_route_answers_the_reference_where_the_zoom_is_one() -> None:
    pos, zoom, se = _route(4.2)
    inliers = np.array([30, 38, 44, 40, 35, 30, 25, 20, 16])  # the one behind verifies best
    assert along_route(2, inliers, zoom, se, pos, 5.0, 10, 0.5) == 4
    # the reach and the share bound the place: the answer is its reference nearest the zero
    assert along_route(2, inliers, zoom, se, pos, 1.0, 10, 0.5) == 3
    assert along_route(2, inliers, zoom, se, pos, 0.5, 10, 0.5) == 2
    assert along_route(2, inliers, zoom, se, pos, 5.0, 10, 0.95) == 2
    # chance-level inliers (at most 10) carry no zoom worth reading
    weak = np.array([6, 8, 10, 9, 8, 7, 6, 5, 4])
    assert along_route(2, weak, zoom, se, pos, 5.0, 10, 0.5) == 2
    assert along_route(-1, inliers, zoom, se, pos, 5.0, 10, 0.5) == -1


def test_along_route_keeps_the_winner_without_a_trend() -> None:
    """A camera looking across its path (the paper's church) sees no zoom between neighbours:
    the noise of the medians alone must not move the answer."""
    pos, _, se = _route(0.0)
    rng = np.random.default_rng(3)
    inliers = np.array([30, 38, 44, 40, 35, 30, 25, 20, 16])
    for _ in range(50):
        flat = rng.normal(0, 0.02, len(pos))
        assert along_route(2, inliers, flat, se, pos, 5.0, 10, 0.5) == 2
    no_zoom = np.full(len(pos), np.nan)
    assert along_route(2, inliers, no_zoom, se, pos, 5.0, 10, 0.5) == 2


def test_nearest_zero_moves_a_winner_whose_own_zoom_says_it_is_elsewhere() -> None:
    """No trend along the place, but the winner's zoom is far from zero (it was taken well
    behind the query): with ``nearest_zero`` the place's reference of least zoom answers."""
    pos, _, se = _route(0.0, 6)
    inliers = np.array([60, 50, 45, 40, 35, 30])
    zoom = np.array([0.2, -0.2, 0.2, -0.01, 0.2, -0.2])  # no line through these
    assert along_route(0, inliers, zoom, se, pos, 9.0, 10, 0.5) == 0
    assert along_route(0, inliers, zoom, se, pos, 9.0, 10, 0.5, nearest_zero=True) == 3
    near_zero = zoom.copy()
    near_zero[0] = 0.04  # within 3 standard errors of zero: the winner stays
    assert along_route(0, inliers, near_zero, se, pos, 9.0, 10, 0.5, nearest_zero=True) == 0


def _view(wall: np.ndarray, step: int, size: tuple[int, int] = (640, 480)) -> np.ndarray:
    """The wall seen after ``step`` steps toward it: a centred crop, resized to the frame."""
    h, w = wall.shape
    cw, ch = round(w * STEP**step), round(h * STEP**step)
    x0, y0 = (w - cw) // 2, (h - ch) // 2
    return cv2.resize(wall[y0 : y0 + ch, x0 : x0 + cw], size, interpolation=cv2.INTER_AREA)


def _walk(surf_reference: Path, tmp_path_factory: pytest.TempPathFactory, preset: str) -> Path:
    """A map of nine photos taken one metre apart walking straight at a graffiti wall."""
    from app.describe.config import preset_config
    from app.localize.prepare import prepare_map
    from app.maps.importers import load_source

    wall = cv2.imread(str(surf_reference / "images" / "graf1.png"), cv2.IMREAD_GRAYSCALE)
    src = tmp_path_factory.mktemp("walk")
    lines = ["name,label,x,y,z"]
    for k in range(9):
        cv2.imwrite(str(src / f"{k:02d}.png"), _view(wall, k))
        lines.append(f"{k:02d}.png,walk,{k},0,0")
    (src / "poses.csv").write_text("\n".join(lines) + "\n")
    out = tmp_path_factory.mktemp("walk-map") / "map"
    prepare_map(load_source(src, "csv"), out, config=preset_config(preset))
    return out


@pytest.fixture(scope="module")
def walk_map(surf_reference: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _walk(surf_reference, tmp_path_factory, "robust")


@pytest.fixture(scope="module")
def xfeat_walk_map(surf_reference: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _walk(surf_reference, tmp_path_factory, "xfeat")


def _query(surf_reference: Path) -> np.ndarray:
    """The photo of step 4 taken again: other light, sensor noise."""
    wall = cv2.imread(str(surf_reference / "images" / "graf1.png"), cv2.IMREAD_GRAYSCALE)
    rng = np.random.default_rng(0)
    photo = _view(wall, 4).astype(np.float32) ** 0.8 * 255**0.2 * 0.9
    return np.clip(photo + rng.normal(0, 4, photo.shape), 0, 255).astype(np.uint8)


def test_zoom_of_real_photos_follows_the_walk(walk_map: Path, surf_reference: Path) -> None:
    """SURF sizes of the inliers give each reference's zoom as the walk made it: positive
    behind the query, negative ahead, (k - 4) log 0.92 in all; the answer is taken at its spot."""
    query = _query(surf_reference)
    ref_map = open_map(walk_map)
    rec = recognize(ref_map, describe_upload(ref_map, query, 1000))
    ev = rec.evidence
    assert ev.zoom is not None and ev.zoom_se is not None
    step = ev.positions[ev.shortlist, 0]
    verified = ev.inliers > 20
    assert verified.sum() >= 5
    expected = (step - 4) * np.log(STEP)
    np.testing.assert_allclose(ev.zoom[verified], expected[verified], atol=0.06)
    assert np.all(ev.zoom_se[verified] < 0.05)
    assert rec.decision.localized and ev.positions[rec.order[0], 0] == 4
    assert (ev.null_inliers, ev.trusted_inliers) == (10, 15)


def test_log_spread_zoom_reads_the_scale_from_where_inliers_lie() -> None:
    rng = np.random.default_rng(5)
    ref = rng.uniform(0, 640, (300, 2))
    centre = np.array([300.0, 200.0])
    query = (ref - centre) * 1.2 + centre + rng.normal(0, 0.7, ref.shape)
    med, se = log_spread_zoom(query, ref, 13.0)
    assert med == pytest.approx(np.log(1.2), abs=0.01)
    assert se == pytest.approx(0.03)  # the floor: a pair's inlier set says no more than that
    assert all(np.isnan(log_spread_zoom(query[:2], ref[:2], 13.0)))


def test_spread_zoom_of_real_xfeat_photos_follows_the_walk(
    xfeat_walk_map: Path, surf_reference: Path
) -> None:
    """XFeat keypoints have no size: the zoom of each verified reference comes from the spread
    of its inliers, (k - 4) log 0.92 as the walk made it, and the answer is taken at its spot."""
    ref_map = open_map(xfeat_walk_map)
    assert ref_map.extract_config.detector == "xfeat"
    rec = recognize(ref_map, describe_upload(ref_map, _query(surf_reference)))
    ev = rec.evidence
    assert ev.zoom is not None
    step = ev.positions[ev.shortlist, 0]
    verified = ev.inliers >= 24
    assert verified.sum() >= 5
    np.testing.assert_allclose(ev.zoom[verified], (step - 4)[verified] * np.log(STEP), atol=0.06)
    assert rec.decision.localized and ev.positions[rec.order[0], 0] == 4
    # a robot session's track judges the frame by XFeat's levels, not SURF's
    assert (ev.null_inliers, ev.trusted_inliers) == (16, 70)
