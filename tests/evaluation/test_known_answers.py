"""ICP-BP and EMD in the comparison, on a map made so that their answers are known.

24 photos on a ring around a cylinder of 3D points, photo k at azimuth 3k degrees. Every
photo is the same texture shifted by 5 grey levels per step, so Equation 1 between photos i
and j is exactly 5 |i - j|: EMD's best reference for an odd query is a neighbour (the earlier
one on a tie). Each photo observes the cylinder's points within 30 degrees of its azimuth, as
in the backends' ring test, so ICP-BP finds neighbours; the paper's Algorithm 1 keeps only a
handful of the cylinder's points (their norms span 8 to 12.8), and a photo left with fewer
than three has no answer.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from app.backends.emd import emd_distances, grey_histogram
from app.backends.salient import algorithm1
from app.evaluation import run_comparison, split_photos
from app.evaluation.tables import read_csv
from app.maps.build import build_map
from app.maps.model import MapSource, SourceImage
from app.maps.store import open_map

N_PHOTOS, STEP = 24, 5


@pytest.fixture(scope="module")
def ring_map(tmp_path_factory: pytest.TempPathFactory) -> Any:
    root = tmp_path_factory.mktemp("ring")
    rng = np.random.default_rng(11)
    base = cv2.GaussianBlur(rng.uniform(0, 80, (120, 160)).astype(np.float32), (0, 0), 3)
    base = (base - base.min()) / (base.max() - base.min()) * 80
    az = rng.uniform(0, 2 * np.pi, 1500)
    points = np.stack([8 * np.cos(az), 8 * np.sin(az), rng.uniform(0, 10, 1500)], axis=1)
    images, obs_point, obs_image = [], [], []
    for k in range(N_PHOTOS):
        a = np.deg2rad(3.0 * k)
        path = root / f"{k + 1:04d}.png"
        cv2.imwrite(str(path), np.round(base + 10 + STEP * k).astype(np.uint8))
        pos = np.array([20 * np.cos(a), 20 * np.sin(a), 1.6])
        images.append(SourceImage(path.name, path, pos, sequence=k + 1, round=1))
        seen = np.flatnonzero(np.abs(np.angle(np.exp(1j * (az - a)))) < np.deg2rad(30))
        obs_point.append(seen)
        obs_image.append(np.full(len(seen), k))
    obs_p = np.concatenate(obs_point).astype(np.int64)
    source = MapSource(
        images=tuple(images),
        points3d=points,
        obs_point=obs_p,
        obs_image=np.concatenate(obs_image).astype(np.int64),
        obs_xy=rng.uniform(0, 120, (len(obs_p), 2)).astype(np.float32),
        name="ring",
    )
    return open_map(build_map(source, root / "map", workers=1).path)


@pytest.fixture(scope="module")
def compared(ring_map: Any, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("ring-compare")
    report = run_comparison(ring_map, ["icp_bp", "emd"], out, refusals=False)
    return out, report


def test_the_maps_histograms_are_shifted_copies(ring_map: Any) -> None:
    hists = np.asarray(ring_map.histograms, np.float64)
    d = emd_distances(hists[3] / hists[3].sum(), hists / hists.sum(axis=1, keepdims=True))
    np.testing.assert_allclose(d, STEP * np.abs(np.arange(N_PHOTOS) - 3), atol=1e-3)
    gray = cv2.imread(str(ring_map.path / "images" / "0004.png"), cv2.IMREAD_GRAYSCALE)
    np.testing.assert_allclose(grey_histogram(gray), hists[3], atol=1e-6)


def test_emd_finds_every_neighbour(compared: tuple[Path, dict]) -> None:
    out, report = compared
    emd = report["backends"]["emd"]
    assert emd["n_queries"] == N_PHOTOS // 2
    assert emd["n1"] == emd["n_queries"]  # best = i - 1 or i + 1 (a tie)
    _, v2 = read_csv(out / "emd_v2.csv")
    assert all(abs(int(r["best_seq"]) - int(r["query_seq"])) == 1 for r in v2)
    np.testing.assert_allclose([float(r["best_score"]) for r in v2], STEP, atol=1e-3)
    # Table 6: query 1 has only references on one side (the best alone is closest); every
    # other query lies between its two nearest references (their mean is closest).
    assert emd["best_average_counts"] == [1, N_PHOTOS // 2 - 1, 0, 0]


def test_icp_bp_finds_neighbours(compared: tuple[Path, dict]) -> None:
    out, report = compared
    icp = report["backends"]["icp_bp"]
    assert icp["n1"] >= icp["n_queries"] - 1 and icp["n1_n2"] == icp["n_queries"]
    assert icp["n_undecided"] == 0
    _, v2 = read_csv(out / "icp_bp_v2.csv")
    gaps = [abs(int(r["best_seq"]) - int(r["query_seq"])) for r in v2]
    assert sorted(gaps)[-2] == 1  # at most one query is off by more than one step


def test_icp_bp_algorithm1_has_no_answer_where_it_keeps_too_few_points(
    ring_map: Any, compared: tuple[Path, dict]
) -> None:
    _, report = compared
    alg1 = report["backends"]["icp_bp_algorithm1"]
    kept = algorithm1(np.asarray(ring_map.points3d))
    assert len(kept) <= 9 and report["icp_salient_points"]["icp_bp_algorithm1"] == len(kept)
    q, _ = split_photos(ring_map)
    too_few = sum(len(np.intersect1d(ring_map.observed_points(int(i)), kept)) < 3 for i in q.ids)
    assert too_few > 0 and alg1["n_undecided"] == too_few
    assert report["icp_salient_points"]["icp_bp"] > 50 * len(kept)


def test_icp_bp_parameters_are_options_and_reported(ring_map: Any, tmp_path: Path) -> None:
    report = run_comparison(
        ring_map, ["icp_bp"], tmp_path / "free", refusals=False, icp_variants=(),
        icp_options={"max_points": None, "tau": 2.0},
    )  # fmt: skip
    config = report["icp_bp_config"]["icp_bp"]
    assert config["max_points"] is None and config["tau"] == 2.0
    assert config["salient"] == "thinning" and config["seed"] == 0
    assert report["backends"]["icp_bp"]["n1"] >= report["n_queries"] - 1


def test_cli_rejects_bad_icp_options(ring_map: Any, tmp_path: Path, capsys: Any) -> None:
    from app.cli import main as cli_main

    out = tmp_path / "bad"
    args = ["evaluate", "--map", str(ring_map.path), "--out", str(out), "--no-progress"]
    assert cli_main([*args, "--icp-max-points", "2"]) == 2
    assert "max_points" in capsys.readouterr().err and not out.exists()
    assert cli_main([*args, "--icp-max-points", "many"]) == 2
    assert "--icp-max-points" in capsys.readouterr().err
