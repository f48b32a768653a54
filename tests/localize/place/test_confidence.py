"""The confidence table: isotonic on hand-checked scores, read back from meta, and fitted on
a real small map at build time."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from app.localize.place.confidence import MIN_SAMPLES, ConfidenceTable, fit_table
from app.maps.calibration_meta import MapCalibration
from app.maps.store import open_map


def test_the_fit_is_non_decreasing_with_a_pseudo_count_either_way() -> None:
    # raw 0.0: 10 answers, 2 right; raw 0.5: 10 answers, 1 right (violates: pooled with 0.0);
    # raw 0.9: 10 answers, all right
    raw = np.r_[np.zeros(10), np.full(10, 0.5), np.full(10, 0.9)]
    right = np.r_[np.arange(10) < 2, np.arange(10) < 1, np.ones(10, bool)]
    table = fit_table(raw, right)
    assert table is not None and table.n == 30
    assert table(0.0) == pytest.approx((3 + 1) / (20 + 2))  # the pooled block
    assert table(0.5) == pytest.approx((3 + 1) / (20 + 2))
    assert table(0.9) == pytest.approx((10 + 1) / (10 + 2))  # never quite 1
    assert table(1.0) == table(0.9)  # flat beyond the last knot
    xs = np.linspace(0, 1, 101)
    assert np.all(np.diff([table(x) for x in xs]) >= -1e-12)
    assert fit_table(raw[: MIN_SAMPLES - 1], right[: MIN_SAMPLES - 1]) is None


def test_a_table_round_trips_and_a_bad_one_is_none() -> None:
    table = fit_table(np.linspace(0, 1, 40), np.linspace(0, 1, 40) > 0.3)
    assert table is not None
    back = ConfidenceTable.from_json(table.to_json())
    assert back is not None and back(0.7) == pytest.approx(table(0.7), abs=1e-6)
    for bad in (None, {}, {"raw": [0, 1], "calibrated": [0.5]}, {"raw": [1, 0], "calibrated":
                [0.1, 0.2]}, {"raw": [0, 1], "calibrated": [0.1, 1.5]}, {"raw": "x"}):  # fmt: skip
        assert ConfidenceTable.from_json(bad) is None


def test_a_built_map_carries_its_table_and_answers_with_it(small_map_dir: Path) -> None:
    """The small scene's map measured its answers on its own photos: the table is there, and
    the confidence of an answer is the table's value of its raw score."""
    ref_map = open_map(small_map_dir)
    stored = MapCalibration.of(ref_map.meta).confidence_table
    table = ConfidenceTable.from_json(stored)
    assert table is not None and table.n >= MIN_SAMPLES
    # photos of mapped places verify; photos with their place left out do not: the table
    # rises from what chance gives to near certainty
    assert table(0.0) < 0.5 < table(0.95)
