"""Every backend refuses what it cannot know, with bounds calibrated per backend on the map."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.backends.base import get_backend
from app.backends.emd import RULES as EMD_RULES
from app.backends.refusal import calibrate_limits
from app.localize import localize, selected_average
from app.localize.calibration import calibrate_backend, calibration_split
from app.localize.prepare import is_calibrated
from app.maps.store import open_map
from app.maps.writer import MapWriter

BACKENDS = ("surf", "icp_bp", "emd")


@pytest.fixture(scope="module")
def ref_map(small_map_dir: Path):  # noqa: ANN201 - a Map
    return open_map(small_map_dir)


def outside(surf_reference: Path) -> dict[str, np.ndarray]:
    """Photos of places the small scene does not show."""
    rng = np.random.default_rng(3)
    photos = {
        "flat grey": np.full((240, 320), 128, np.uint8),
        "noise": rng.integers(0, 256, (240, 320), dtype=np.uint8),
    }
    for name in ("graf1_640x480.png", "box.png", "leuvenA_640x480.png"):
        photos[name] = cv2.imread(str(surf_reference / "images" / name), cv2.IMREAD_GRAYSCALE)
    return photos


def test_calibration_is_stored_per_backend(ref_map) -> None:  # noqa: ANN001
    cal = ref_map.meta["calibration"]
    assert is_calibrated(ref_map.path)
    assert set(cal["backends"]) == set(BACKENDS)
    for name in BACKENDS:
        entry = cal["backends"][name]
        sel = entry["average_selection"]
        assert sel["backend"] == name and sel["protocol"] == "odd-even"
        assert sum(sel["counts"]) == sel["n_queries"] > 0
        assert selected_average(ref_map, name) == sel["n"] == int(np.argmax(sel["counts"])) + 1
    assert ref_map.meta["average_selection"] == cal["backends"]["surf"]["average_selection"]
    assert set(cal["backends"]["icp_bp"]["refusal"]["limits"]) == {
        "distinctive", "residual", "contrast"}  # fmt: skip
    # EMD's bounds, recomputed here from each odd photo judged against the even ones
    _, queries, refs = calibration_split(ref_map)
    scorer = get_backend("emd").prepare(ref_map, refs)
    samples: dict[str, list[float]] = {"best": [], "contrast": []}
    for q in queries:
        rows = scorer.score_map_image(int(q))
        samples["best"].append(float(rows.min()))
        samples["contrast"].append(float(rows.min() / np.median(rows)))
    want = calibrate_limits(samples, EMD_RULES, cal["quantile"])
    assert cal["backends"]["emd"]["refusal"]["limits"] == pytest.approx(want)
    assert want["best"] == pytest.approx(1.25 * max(samples["best"]), rel=0.05)


@pytest.mark.parametrize("backend", BACKENDS)
def test_places_the_map_does_not_cover_are_refused(
    ref_map,
    surf_reference: Path,
    backend: str,  # noqa: ANN001
) -> None:
    for name, gray in outside(surf_reference).items():
        result = localize(ref_map, gray, backend=backend)
        assert not result.localized, (backend, name, result.matches[:1])
        assert result.estimate is None and result.reason, (backend, name)
    grey = localize(ref_map, np.full((240, 320), 128, np.uint8), backend=backend)
    words = {"surf": "too few features", "icp_bp": "SURF features matched",
             "emd": "grey-level histogram"}  # fmt: skip
    assert words[backend] in grey.reason


@pytest.mark.parametrize("backend", BACKENDS)
def test_new_photos_of_the_mapped_place_are_localized(
    ref_map,
    small_scene_flat_dir: Path,
    backend: str,  # noqa: ANN001
) -> None:
    """The same views rendered in other light (jitter off): photos the map has never seen."""
    for seq in (3, 22, 45, 58):
        path = small_scene_flat_dir / "images" / f"{seq:04d}.png"
        result = localize(ref_map, cv2.imread(str(path), cv2.IMREAD_GRAYSCALE), backend=backend)
        assert result.localized, (backend, seq, result.reason)
        assert result.estimate is not None
        assert result.estimate.n == min(selected_average(ref_map, backend), len(result.averages))


def test_icp_bp_calibration_lifts_without_the_photos_own_descriptors(ref_map) -> None:  # noqa: ANN001
    """Odd photos are lifted against point descriptors of the even photos only: a photo of
    the map matches fewer points than when its own keypoints are in the means."""
    _, queries, refs = calibration_split(ref_map)
    q = int(queries[len(queries) // 2])
    against_refs = get_backend("icp_bp").prepare(ref_map, refs).judge_map_image(q)
    against_all = get_backend("icp_bp").prepare(ref_map).judge_map_image(q)
    assert 0 < against_refs.verdict.evidence["distinctive"] < against_all.verdict.evidence[
        "distinctive"]  # fmt: skip


def test_a_map_without_calibration(small_map_dir: Path, tmp_path: Path) -> None:
    """Stale maps (built before per-backend calibration) keep working: ICP-BP refuses by its
    floor (3 points), EMD does not refuse; recalibrating adds the bounds."""
    copy = tmp_path / "map"
    shutil.copytree(small_map_dir, copy)
    writer = MapWriter(copy)
    writer.set_meta("calibration", None)
    assert not is_calibrated(copy)
    stale = open_map(copy)
    grey = np.full((240, 320), 128, np.uint8)
    assert not localize(stale, grey, backend="icp_bp").localized
    assert localize(stale, grey, backend="emd").localized
    entry = calibrate_backend(stale, "emd")
    assert entry["refusal"]["n_queries"] == len(calibration_split(stale)[1])
