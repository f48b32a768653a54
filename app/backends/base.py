"""The backend protocol and registry.

A backend scores one query photo against every reference of a map (the paper's three ways:
SURF matching, ICP-BP on salient 3D points, EMD on grey-level histograms). ``prepare`` does the
per-map work once (an index of the references, point sets, histograms); the returned scorer
answers queries, either an uploaded photo or a photo already in the map (which the evaluation
uses, so that it can reuse stored features and observed 3D points), and judges whether its
answer can be told (``judge_image``, ``judge_map_image``: the scores and a ``Verdict``), by
its own rules (``app.backends.refusal``). Every backend answers all of it alike: the callers
(``app.localize``, the calibration, the evaluation) never ask which backend they hold.
"""

from __future__ import annotations

import importlib
from typing import Protocol

import numpy as np

from app.backends.refusal import Judged, Rule
from app.errors import BackendNotImplemented
from app.maps.model import ReferenceMap


class Scorer(Protocol):
    """Scores of one query against the prepared references (aligned with ``reference_ids``),
    and the backend's verdict on them.

    rules: the refusal rules whose bounds a map's calibration sets from its own photos
    (``app.localize.calibration``); empty when the backend's bounds are fixed.
    """

    reference_ids: np.ndarray  # (R,) int64, the references scored, in map row order
    higher_is_better: bool
    rules: tuple[Rule, ...]

    def score_image(self, gray: np.ndarray) -> np.ndarray:
        """(R,) float64 scores of an uploaded photo, (H, W) uint8 greyscale."""
        ...

    def score_map_image(self, image_id: int) -> np.ndarray:
        """(R,) float64 scores of a photo of the map itself (from its stored data)."""
        ...

    def judge_image(self, gray: np.ndarray) -> Judged:
        """The scores of an uploaded (H, W) uint8 photo and the verdict of the rules on them."""
        ...

    def judge_map_image(self, image_id: int, exclude: int | None = None) -> Judged:
        """The same for a photo of the map, as an upload of it would be judged; the reference
        ``exclude`` (leave-one-out) is left out of the ranking and of the evidence."""
        ...


class Backend(Protocol):
    """name: as registered; fixed_rule: in words, the refusal rule whose bounds are fixed
    rather than calibrated (recorded in a map's calibration when its scorers have no
    ``rules``; None: none)."""

    name: str
    higher_is_better: bool
    fixed_rule: str | None

    def prepare(self, ref_map: ReferenceMap, reference_ids: np.ndarray | None = None) -> Scorer:
        """Per-map work; ``reference_ids`` restricts the references (default: all images)."""
        ...


# name -> "module:attribute" of a zero-argument factory returning a Backend.
REGISTRY: dict[str, str] = {
    "surf": "app.backends.surf:SurfBackend",
    "icp_bp": "app.backends.icp_bp:IcpBpBackend",
    "emd": "app.backends.emd:EmdBackend",
}


def backend_names() -> list[str]:
    return list(REGISTRY)


def get_backend(name: str) -> Backend:
    """The backend registered under ``name``.

    Raises ValueError for an unknown name (listing the valid ones) and BackendNotImplemented
    when the name is known but its module is not available in this build.
    """
    if name not in REGISTRY:
        raise ValueError(f"unknown backend {name!r}; valid backends: {', '.join(REGISTRY)}")
    module_name, _, attr = REGISTRY[name].partition(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name != module_name:
            raise
        raise BackendNotImplemented(f"backend {name!r} is not built yet") from exc
    factory = getattr(module, attr)
    backend: Backend = factory()
    return backend
