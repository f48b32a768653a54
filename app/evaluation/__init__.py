"""Evaluations of maps and backends: the paper's three-way comparison (``run_comparison``).

``analysis`` scores and tables of one run (protocol and file columns in its docstring),
``comparison`` the driver, ``tables`` / ``figures`` / ``report`` its outputs, ``paper`` the
seed paper's own figures.
"""

from app.evaluation.analysis import Analysis, BackendRun, Photos, analyse, split_photos
from app.evaluation.comparison import check_backends, run_comparison, score_backend

__all__ = [
    "Analysis",
    "BackendRun",
    "Photos",
    "analyse",
    "check_backends",
    "run_comparison",
    "score_backend",
    "split_photos",
]
