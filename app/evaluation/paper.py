"""The seed paper's figures that every comparison report sets beside its own (Tables 6-8)."""

from __future__ import annotations

from typing import Any

TITLES = {
    "surf": "SURF",
    "icp_bp": "ICP-BP",
    "icp_bp_algorithm1": "ICP-BP (Algorithm 1)",
    "emd": "EMD",
}

# The paper's results (239 queries, MATLAB on an i5-3210M laptop), quoted in issue 5.
PAPER: dict[str, dict[str, Any]] = {
    "surf": {
        "n1": 215,
        "n1_n2": 227,
        "n_queries": 239,
        "best_average_counts": [117, 98, 17, 12],
        "query_ms_mean": 1650.0,
    },
    "icp_bp": {
        "n1": 149,
        "n1_n2": 169,
        "n_queries": 239,
        "best_average_counts": [112, 67, 21, 34],
        "query_ms_mean": 205_580.0,
    },
    "emd": {
        "n1": 114,
        "n1_n2": 146,
        "n_queries": 239,
        "best_average_counts": [111, 69, 29, 30],
        "query_ms_mean": 11_770.0,
    },
}


def paper_of(run_name: str) -> dict[str, Any] | None:
    """The paper's figures for a run: its backend's (an ICP-BP variant gets ICP-BP's)."""
    if run_name in PAPER:
        return PAPER[run_name]
    if run_name.startswith("icp_bp_"):
        return PAPER["icp_bp"]
    return None


def title(run_name: str) -> str:
    return TITLES.get(run_name, run_name)
