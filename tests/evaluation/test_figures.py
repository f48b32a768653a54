"""The comparison's figures hold the data they claim, its refusals are counted, and a run with
the photometric jitter off sets its Table 7 beside this one."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from app.evaluation import run_comparison
from app.evaluation.analysis import Photos
from app.evaluation.figures import choose_query
from app.evaluation.tables import read_csv
from app.localize import selected_average
from app.localize.prepare import prepare_map
from app.maps.importers import load_source


def _figures(out: Path) -> dict[str, dict[str, Any]]:
    doc = json.loads((out / "figures.json").read_text())
    return {f["file"]: f for f in doc["figures"]}


def _scores(out: Path, run: str) -> tuple[np.ndarray, np.ndarray, list[dict[str, str]]]:
    header, rows = read_csv(out / f"{run}_scores.csv")
    ref_ids = np.array([int(c[4:]) for c in header[1:]])
    return ref_ids, np.array([[float(r[c]) for c in header[1:]] for r in rows]), rows


def test_every_paper_figure_is_drawn(compared: tuple[Path, dict, list]) -> None:
    out, report, _ = compared
    numbers = {f["number"] for f in report["figures"] if f["number"]}
    assert numbers == set(range(9, 20))
    for fig in report["figures"]:
        img = cv2.imread(str(out / fig["file"]))
        assert img is not None and img.shape[0] >= 300 and img.shape[1] >= 500, fig["file"]
        assert img.std() > 10, fig["file"]  # not a blank canvas


@pytest.mark.parametrize("run", ["surf", "icp_bp", "icp_bp_algorithm1", "emd"])
def test_matrix_and_query_figures_plot_the_scores(
    compared: tuple[Path, dict, list], run: str
) -> None:
    out, report, _ = compared
    figs = _figures(out)
    ref_ids, mat, rows = _scores(out, run)
    m = figs[f"{run}_matrix.png"]["data"]
    assert m["shape"] == list(mat.shape) and m["mean"] == pytest.approx(mat.mean())
    assert m["max"] == pytest.approx(mat.max() / mat.mean())
    d = figs[f"{run}_query.png"]["data"]
    fq = report["figure_query"]
    assert d["query_index"] == fq["index"] and d["query_seq"] == fq["seq"]
    np.testing.assert_allclose(d["scores"], mat[fq["index"]])
    assert int(rows[fq["index"]]["query_id"]) == d["query_id"]
    higher = report["backends"][run]["higher_is_better"]
    good = mat[fq["index"]] * (1 if higher else -1)
    cols = [int(np.flatnonzero(ref_ids == p["ref_id"])[0]) for p in d["peaks"]]
    assert cols[0] == int(np.argmax(good))  # the best reference is the main peak
    for c in cols[1:]:  # the others are local peaks along the references
        assert c == 0 or good[c] >= good[c - 1]
        assert c == len(good) - 1 or good[c] >= good[c + 1]
    assert 1 <= len(d["neighbours"]) <= 2


def test_error_and_position_figures_match_the_csvs(compared: tuple[Path, dict, list]) -> None:
    out, report, _ = compared
    figs = _figures(out)
    for run in report["runs"]:
        _, v1 = read_csv(out / f"{run}_v1.csv")
        _, v2 = read_csv(out / f"{run}_v2.csv")
        np.testing.assert_allclose(
            figs["errors_v1.png"]["data"][run], [float(r["min_error"]) for r in v1], rtol=1e-5
        )
        np.testing.assert_allclose(
            figs["errors_v2.png"]["data"][run], [float(r["error"]) for r in v2], rtol=1e-5
        )
        pos = figs[f"{run}_positions.png"]["data"]
        n = pos["n"]
        assert n == report["selected_average"][run]
        np.testing.assert_allclose(
            pos["errors"], [float(r[f"avg{n}_error"]) for r in v1], rtol=1e-5
        )
        np.testing.assert_allclose(
            np.asarray(pos["answer"])[:, 0], [float(r[f"avg{n}_x"]) for r in v1], atol=1e-4
        )
    assert report["selected_average"]["surf"] == selected_average(_map(report), "surf")
    salient = figs["icp_bp_salient.png"]["data"]
    assert (
        salient["icp_bp"] == report["icp_salient_points"]["icp_bp"] > salient["icp_bp_algorithm1"]
    )


def _map(report: dict) -> Any:
    from app.maps.store import open_map

    return open_map(Path(report["map_path"]))


def test_version1_has_the_averaged_scores(compared: tuple[Path, dict, list]) -> None:
    out, report, _ = compared
    for run in report["runs"]:
        _, v1 = read_csv(out / f"{run}_v1.csv")
        for r in v1[:5]:
            best = [float(r[f"best{k}_score"]) for k in range(1, 5)]
            for k in range(1, 5):
                assert float(r[f"avg{k}_score"]) == pytest.approx(np.mean(best[:k]))


def test_figure_query_is_the_papers_image_101_when_there() -> None:
    def photos(seqs: list[int]) -> Photos:
        n = len(seqs)
        return Photos(np.arange(n), np.array(seqs), np.array([""] * n, object), np.zeros((n, 3)))

    assert choose_query(photos([97, 99, 101, 103, 105, 107]), None) == 2
    assert choose_query(photos([1, 3, 5, 7]), None) == 2  # no 101: the middle one
    assert choose_query(photos([1, 3, 5, 7]), 1) == 1
    with pytest.raises(ValueError, match="figure query"):
        choose_query(photos([1, 3]), 5)


def test_refusals_are_counted(compared: tuple[Path, dict, list]) -> None:
    out, report, _ = compared
    ref = report["refusal"]
    assert ref["outside_photos"] == ["flat-grey", "noise", "box.png", "graf1_640x480.png"]
    for name in ("surf", "icp_bp", "emd"):
        b = ref["backends"][name]
        assert b["outside_refused"] == 4 and b["outside_rate"] == 1.0
        assert all(v["refused"] and v["reason"] for v in b["outside"].values())
        assert b["own_queries"] == report["n_queries"]
        assert b["own_refused"] <= 0.1 * b["own_queries"]
    _, rows = read_csv(out / "refusal.csv")
    assert [r["photo"] for r in rows[:4]] == ref["outside_photos"]
    assert all(r["emd_refused"] == "1" for r in rows[:4])


def test_jitter_off_beside_jitter_on(
    compared: tuple[Path, dict, list],
    small_scene_flat_dir: Path,
    tmp_path_factory: pytest.TempPathFactory,
) -> None:
    out_on, report_on, _ = compared
    flat_map = prepare_map(load_source(small_scene_flat_dir), tmp_path_factory.mktemp("flat") / "m")
    out_off = tmp_path_factory.mktemp("compare-flat")
    off = run_comparison(flat_map, ["emd"], out_off, refusals=False, icp_variants=())
    assert off["source_photometric"] == {"exposure": 0.0, "gamma": 0.0, "white_balance": 0.0}
    vs_out = tmp_path_factory.mktemp("versus")
    both = run_comparison(
        _map(report_on), ["emd"], vs_out, refusals=False, versus=out_off,
        labels=("jitter on", "jitter off"),
    )  # fmt: skip
    v = both["versus"]
    assert v["backends"]["emd"]["jitter off"]["n1"] == off["backends"]["emd"]["n1"]
    assert v["backends"]["emd"]["jitter on"]["n1"] == report_on["backends"]["emd"]["n1"]
    # the tone change of one view, measured directly from both maps' histograms
    tv = v["tone_and_view"]
    on_h, off_h = np.asarray(_map(report_on).histograms), np.asarray(flat_map.histograms)
    tone = np.abs(np.cumsum(on_h - off_h, axis=1)[:, :-1]).sum(axis=1)
    assert tv["tone_median"] == pytest.approx(np.median(tone), rel=1e-4)
    assert tv["tone_median"] > 0.5 and "photometric.png" in both["files"]
    assert "jitter on beside jitter off" in (vs_out / "report.md").read_text()
