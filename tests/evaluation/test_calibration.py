"""Expected calibration error and the reliability bins, on hand-checked cases."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from app.evaluation.calibration import (
    expected_calibration_error,
    reliability,
    write_reliability,
)


def test_a_calibrated_confidence_has_no_error() -> None:
    # of ten answers said at 0.8, eight are right; of ten at 0.25 (bin 0.2-0.3), two or three
    conf = np.r_[np.full(10, 0.8), np.full(4, 0.25)]
    ok = np.r_[np.ones(8), np.zeros(2), np.ones(1), np.zeros(3)].astype(bool)
    rel = reliability(conf, ok)
    assert rel.count[8] == 10 and rel.count[2] == 4 and rel.count.sum() == 14
    assert rel.accuracy[8] == pytest.approx(0.8) and rel.confidence[2] == pytest.approx(0.25)
    assert rel.ece == pytest.approx(0.0)
    assert np.isnan(rel.accuracy[0])  # an empty bin


def test_the_error_weighs_each_bin_by_its_answers() -> None:
    # bin 0.9: 3 answers, 1 right -> |1/3 - 0.95| = 0.6167; bin 0.1: 1 answer, right -> 0.85
    conf = np.array([0.95, 0.95, 0.95, 0.15])
    ok = np.array([True, False, False, True])
    want = (3 * abs(1 / 3 - 0.95) + 1 * abs(1.0 - 0.15)) / 4
    assert expected_calibration_error(conf, ok) == pytest.approx(want)
    assert reliability(np.array([1.0]), np.array([True])).count[-1] == 1  # 1.0 is in the top bin
    assert expected_calibration_error(np.zeros(0), np.zeros(0, bool)) == 0.0
    with pytest.raises(ValueError):
        reliability(np.zeros(3), np.zeros(2, bool))


def test_the_reliability_diagram_is_a_png(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    conf = rng.uniform(size=200)
    ok = rng.uniform(size=200) < conf
    out = tmp_path / "r.png"
    write_reliability(out, {"a": reliability(conf, ok), "b": reliability(conf, ~ok)})
    assert out.read_bytes()[:4] == b"\x89PNG"
