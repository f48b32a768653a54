"""Refusal rules: judging evidence against bounds, calibrating the bounds, reading them back."""

from __future__ import annotations

import numpy as np
import pytest

from app.backends.refusal import (
    Rule,
    calibrate_limits,
    contrast,
    judge,
    read_limits,
)

RULES = (
    Rule("count", upper=False, floor=3.0, message="only {value:.0f} < {limit:.0f}"),
    Rule("cost", upper=True, message="cost {value:.2f} > {limit:.2f}"),
)


def test_first_failed_rule_gives_the_reason() -> None:
    limits = {"count": 10.0, "cost": 0.5}
    ok = judge({"count": 12, "cost": 0.4}, RULES, limits)
    assert ok.ok and ok.reason is None and ok.evidence == {"count": 12, "cost": 0.4}
    few = judge({"count": 4, "cost": 0.9}, RULES, limits)
    assert not few.ok and few.reason == "only 4 < 10"  # the first rule that fails
    dear = judge({"count": 10, "cost": 0.51}, RULES, limits)
    assert not dear.ok and dear.reason == "cost 0.51 > 0.50"
    assert not judge({"count": 50, "cost": float("nan")}, RULES, limits).ok


def test_without_calibration_only_floors_apply() -> None:
    assert judge({"count": 3, "cost": 99.0}, RULES, None).ok
    refused = judge({"count": 2, "cost": 0.0}, RULES, None)
    assert not refused.ok and refused.reason == "only 2 < 3"
    # a calibration never loosens a rule past its floor
    assert not judge({"count": 2, "cost": 0.0}, RULES, {"count": 1.0}).ok


def test_calibrated_limits_are_quantiles_on_each_rules_side() -> None:
    rng = np.random.default_rng(0)
    counts = rng.integers(20, 80, 200).astype(float)
    costs = rng.uniform(0.2, 0.6, 200)
    limits = calibrate_limits({"count": counts, "cost": costs}, RULES, 0.95)
    assert limits["cost"] == pytest.approx(np.quantile(costs, 0.95, method="higher"))
    assert limits["count"] == pytest.approx(np.quantile(counts, 0.05, method="lower"))
    refused = [
        not judge({"count": c, "cost": k}, RULES, limits).ok
        for c, k in zip(counts, costs, strict=True)
    ]
    # each rule refuses about 5 % of the genuine queries it was calibrated on
    assert 0.04 <= np.mean(refused) <= 0.11
    with pytest.raises(ValueError, match="quantile"):
        calibrate_limits({}, RULES, 0.4)
    assert calibrate_limits({"cost": [np.nan]}, RULES, 0.99) == {}


def test_slack_loosens_each_side() -> None:
    values = {"a": [10.0, 20.0, 30.0], "b": [1.0, 2.0, 3.0]}
    rules = (
        Rule("a", upper=False, slack=0.5, message=""),
        Rule("b", upper=True, slack=1.25, message=""),
    )
    assert calibrate_limits(values, rules, 1.0) == {"a": 5.0, "b": 3.75}


def test_contrast_of_distances() -> None:
    assert contrast(np.array([1.0, 4.0, 4.0, 10.0])) == pytest.approx(0.25)
    assert contrast(np.array([3.0, 3.0, 3.0])) == pytest.approx(1.0)
    assert np.isnan(contrast(np.array([2.0])))


def test_read_limits_from_a_maps_meta() -> None:
    meta = {"calibration": {"backends": {"emd": {"refusal": {"limits": {"best": 4, "x": "?"}}}}}}
    assert read_limits(meta, "emd") == {"best": 4.0}
    assert read_limits(meta, "icp_bp") is None
    assert read_limits({}, "emd") is None and read_limits(None, "emd") is None
