"""The paper's comparison end to end on the small synthetic scene (60 photos, two rounds)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.backends.base import get_backend
from app.errors import BackendUnavailable
from app.evaluation import run_comparison, split_photos
from app.evaluation.tables import V2_HEADER, read_csv, v1_header
from app.maps.build import build_map
from app.maps.importers import load_source
from app.maps.model import MapSource
from app.maps.store import open_map

BACKENDS = ["surf", "icp_bp", "emd"]


@pytest.fixture(scope="module")
def scene(small_scene_dir: Path) -> Path:
    return small_scene_dir


@pytest.fixture(scope="module")
def small_map(eval_map: Any) -> Any:
    return eval_map


def test_every_file_with_documented_columns(compared: tuple[Path, dict, list]) -> None:
    out, report, seen = compared
    for name in report["files"]:
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    for b in [*BACKENDS, "icp_bp_algorithm1"]:
        for suffix in ("_v1.csv", "_v2.csv", "_scores.csv", "_matrix.png", "_query.png",
                       "_positions.png"):  # fmt: skip
            assert f"{b}{suffix}" in report["files"]
        assert (out / f"{b}_matrix.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        header, rows = read_csv(out / f"{b}_v1.csv")
        assert header == v1_header() and len(rows) == report["n_queries"]
        header, rows = read_csv(out / f"{b}_v2.csv")
        assert header == V2_HEADER and len(rows) == report["n_queries"]
        header, rows = read_csv(out / f"{b}_scores.csv")
        assert len(header) == 1 + report["n_references"] and len(rows) == report["n_queries"]
    assert json.loads((out / "report.json").read_text()) == report
    md = (out / "report.md").read_text()
    titles = ("Tables 2-5", "Table 6", "Table 7", "Table 8", "Refusals", "Figures",
              "SURF (paper)", "ICP-BP (paper)", "EMD (paper)", "ICP-BP (Algorithm 1)")  # fmt: skip
    for title in titles:
        assert title in md
    for name in ("errors_v1.png", "errors_v2.png", "icp_bp_salient.png", "figures.json",
                 "refusal.csv", "table6.csv", "table7.csv", "table8.csv"):  # fmt: skip
        assert name in report["files"]
    for fig in report["figures"]:
        assert f"`{fig['file']}`" in md
    assert seen == sorted(seen) and seen[-1] == 1.0


def test_report_keys_and_protocol(compared: tuple[Path, dict, list], small_map: Any) -> None:
    _, report, _ = compared
    seqs = [small_map.image(int(i)).sequence for i in small_map.image_ids]
    assert report["n_queries"] == sum(s % 2 for s in seqs)
    assert report["n_references"] == len(seqs) - report["n_queries"]
    for b in BACKENDS:
        s = report["backends"][b]
        assert report[b] == s  # per backend at the top level too
        for key in ("n_queries", "n1", "n1_n2", "n1_accuracy", "n1_n2_accuracy",
                    "best_average_counts", "query_ms_mean", "query_ms_median"):  # fmt: skip
            assert key in s, (b, key)
        assert (
            len(s["best_average_counts"]) == 4 and sum(s["best_average_counts"]) == s["n_queries"]
        )
        assert 0 <= s["n1"] <= s["n1_n2"] <= s["n_queries"]
        assert s["n1_accuracy"] == pytest.approx(s["n1"] / s["n_queries"])
        assert s["query_ms_mean"] > 0


@pytest.mark.parametrize("backend", BACKENDS)
def test_n1_counts_match_the_csv(compared: tuple[Path, dict, list], backend: str) -> None:
    out, report, _ = compared
    _, v2 = read_csv(out / f"{backend}_v2.csv")
    gap = np.array([abs(int(r["best_seq"]) - int(r["query_seq"])) for r in v2])
    s = report["backends"][backend]
    # odd queries against even references: N1 = i +- 1, N2 = i +- 3.
    assert s["n1"] == int(np.sum(gap == 1))
    assert s["n1_n2"] == int(np.sum((gap == 1) | (gap == 3)))
    # the best of version 2 is the best of the raw score rows.
    header, scores = read_csv(out / f"{backend}_scores.csv")
    ref_ids = np.array([int(c[4:]) for c in header[1:]])
    mat = np.array([[float(r[c]) for c in header[1:]] for r in scores])
    pick = np.argmax(mat, axis=1) if s["higher_is_better"] else np.argmin(mat, axis=1)
    np.testing.assert_array_equal(ref_ids[pick], [int(r["best_id"]) for r in v2])
    # Table 6 from version 1: the closest of the four averages.
    _, v1 = read_csv(out / f"{backend}_v1.csv")
    errs = np.array([[float(r[f"avg{k}_error"]) for k in range(1, 5)] for r in v1])
    counts = np.bincount(np.argmin(errs, axis=1), minlength=4)
    assert s["best_average_counts"] == counts.tolist()


def test_surf_finds_neighbours_on_the_small_scene(compared: tuple[Path, dict, list]) -> None:
    _, report, _ = compared
    surf = report["backends"]["surf"]
    assert surf["n1_n2_accuracy"] >= 0.9, surf


def test_given_queries_and_bad_backends(small_map: Any, tmp_path: Path) -> None:
    ids = small_map.image_ids[:3]
    report = run_comparison(small_map, ["emd"], tmp_path / "given", queries=ids)
    assert report["n_queries"] == 3 and report["n_references"] == len(small_map.image_ids) - 3
    with pytest.raises(ValueError, match="valid backends"):
        run_comparison(small_map, ["sift"], tmp_path / "bad")
    assert not (tmp_path / "bad").exists()


def test_external_queries_are_lifted_for_icp_bp(
    scene: Path, small_map: Any, tmp_path: Path
) -> None:
    source = load_source(scene)
    photos = [im for im in source.images if im.round == 1 and im.sequence % 4 == 1]
    queries = MapSource(images=tuple(photos), name="round-1")
    q, refs = split_photos(small_map, queries)
    assert len(q) == len(photos) >= 8 and len(refs) == len(small_map.image_ids)
    report = run_comparison(small_map, ["icp_bp"], tmp_path / "ext", queries=queries)
    _, v2 = read_csv(tmp_path / "ext" / "icp_bp_v2.csv")
    assert {int(r["query_id"]) for r in v2} == {-1}
    # each photo is also a reference: lifted, most land on themselves or a near neighbour.
    gaps = np.array([abs(int(r["best_seq"]) - int(r["query_seq"])) for r in v2])
    assert np.median(gaps) <= 3, gaps
    assert report["backends"]["icp_bp"]["n_queries"] == len(photos)


def test_icp_bp_needs_3d_points(scene: Path, tmp_path: Path) -> None:
    source = load_source(scene)
    bare = MapSource(images=source.images[:4], name="bare")
    ref_map = open_map(build_map(bare, tmp_path / "bare", workers=1).path)
    with pytest.raises(BackendUnavailable, match="no 3D points"):
        get_backend("icp_bp").prepare(ref_map)
    # the comparison refuses it up front, before any long run or output.
    with pytest.raises(BackendUnavailable, match="surf or emd"):
        run_comparison(ref_map, ["emd", "icp_bp"], tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_analyse_hand_checked() -> None:
    from app.evaluation.analysis import BackendRun, Photos, analyse, neighbour_orders

    def photos(seqs: list[int], xs: list[float]) -> Photos:
        return Photos(
            ids=np.array(seqs, np.int64),
            sequences=np.array(seqs, np.int64),
            labels=np.array([""] * len(seqs), dtype=object),
            positions=np.array([[x, 0.0, 0.0] for x in xs]),
        )

    q = photos([3, 5], [3.0, 5.0])
    refs = photos([2, 4, 6, 8, 10], [2.0, 4.0, 6.0, 8.0, 10.0])
    # query 3 prefers 8 then 2, 4, 6; query 5 prefers 6, 4, 10, 8.
    scores = np.array([[3.0, 2.0, 1.0, 4.0, 0.0], [0.0, 3.0, 4.0, 1.0, 2.0]])
    an = analyse(BackendRun("x", True, scores, np.ones(2), 0.0), q, refs)
    np.testing.assert_array_equal(an.top, [[3, 0, 1, 2], [2, 1, 4, 3]])
    np.testing.assert_allclose(an.averages[0, :, 0], [8.0, 5.0, 14 / 3, 5.0])
    np.testing.assert_allclose(an.avg_errors[0], [5.0, 2.0, 5 / 3, 2.0])
    np.testing.assert_array_equal(an.best_average, [3, 2])  # 5 = mean of 6 and 4
    np.testing.assert_array_equal(an.neighbour_order, [3, 1])  # |8-3| = 5 is the third gap
    assert neighbour_orders(np.array([0]), refs.sequences, np.array([0]))[0] == 0


def test_pose_rank_sees_a_closed_round_wrap() -> None:
    from app.evaluation.analysis import pose_ranks

    # references every 2 degrees on a unit circle, query at 1 degree: its nearest cameras are
    # the references at 0 and 2 degrees; the one at 358 degrees is third, though by index it
    # is the farthest of all. The references at 180 and 182 degrees are equally far (the
    # antipode is 181): a tie counts in the query's favour, so both rank len - 1.
    ang = np.deg2rad(np.arange(0, 360, 2.0))
    refs = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], axis=1)
    q = np.array([[np.cos(np.deg2rad(1.0)), np.sin(np.deg2rad(1.0)), 0.0]] * 4)
    best = np.array([0, 1, len(ang) - 1, 90])
    np.testing.assert_array_equal(pose_ranks(q, refs, best), [1, 1, 3, len(ang) - 1])


def test_photos_without_sequence_are_left_out_of_the_split(
    small_map: Any, scene: Path, tmp_path: Path
) -> None:
    """A reference added without an acquisition number (as the admin API does by default)
    stays out of the odd/even protocol instead of making the comparison impossible."""
    import shutil

    from app.maps.writer import MapWriter

    copy = tmp_path / "map"
    shutil.copytree(small_map.path, copy)
    photo = sorted((scene / "images").glob("*.png"))[3]
    edited = MapWriter(copy).add(
        photo, position=[1.0, 2.0, 1.6], label="added", sequence=0, name="added.png"
    )
    added = int(max(edited.image_ids))
    q, refs = split_photos(edited)
    q0, refs0 = split_photos(small_map)
    assert added not in q.ids and added not in refs.ids
    np.testing.assert_array_equal(q.ids, q0.ids)
    np.testing.assert_array_equal(refs.ids, refs0.ids)
    report = run_comparison(edited, ["emd"], tmp_path / "out")
    assert report["n_excluded_unsequenced"] == 1
    assert report["n_queries"] == len(q0.ids)
