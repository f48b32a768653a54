"""One contract for every backend: scores and a verdict of an upload and of a map photo, and
one table that says how each backend answers ``localize``."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from app.backends.base import backend_names, get_backend
from app.backends.refusal import Rule, Verdict
from app.backends.surf import MIN_FEATURES, MIN_MATCHES, SurfBackend, SurfMatchConfig
from app.localize import localize
from app.localize.pipeline import LOCALIZERS, localizer_of
from app.localize.scored_answer import localize_scored
from app.maps.store import open_map


@pytest.fixture(scope="module")
def ref_map(small_map_dir: Path):  # noqa: ANN201 - a Map
    return open_map(small_map_dir)


def _gray(map_dir: Path, ref_map, row: int) -> np.ndarray:  # noqa: ANN001
    rec = ref_map.image(int(ref_map.image_ids[row]))
    gray = cv2.imread(str(map_dir / "images" / rec.name), cv2.IMREAD_GRAYSCALE)
    assert gray is not None
    return gray


@pytest.mark.parametrize("name", backend_names())
def test_every_backend_judges_uploads_and_map_photos(name, ref_map, small_map_dir) -> None:  # noqa: ANN001
    backend = get_backend(name)
    assert backend.fixed_rule is None or isinstance(backend.fixed_rule, str)
    scorer = backend.prepare(ref_map)
    assert all(isinstance(rule, Rule) for rule in scorer.rules)
    r = len(scorer.reference_ids)
    q = int(ref_map.image_ids[7])
    for judged in (scorer.judge_map_image(q), scorer.judge_image(_gray(small_map_dir, ref_map, 7))):
        assert judged.scores.shape == (r,) and judged.scores.dtype == np.float64
        assert isinstance(judged.verdict, Verdict)
        assert judged.verdict.ok, judged.verdict.reason  # a photo of the map is told
        assert judged.scored and judged.verdict.evidence
        best = int(
            np.argmax(judged.scores) if scorer.higher_is_better else np.argmin(judged.scores)
        )
        assert int(scorer.reference_ids[best]) == q  # its own photo is closest
    left_out = scorer.judge_map_image(q, exclude=q)
    assert not np.isfinite(left_out.scores[scorer.reference_ids == q]).any()


def test_surf_judges_with_the_fixed_bounds(ref_map, small_map_dir) -> None:  # noqa: ANN001
    backend = get_backend("surf")
    assert backend.fixed_rule == "min_features / min_matches (service settings)"
    scorer = backend.prepare(ref_map)
    assert scorer.rules == ()
    flat = scorer.judge_image(np.full((240, 320), 128, np.uint8))
    assert not flat.verdict.ok and flat.n_features == 0
    assert flat.verdict.reason == f"too few features (0 < {MIN_FEATURES})"
    # a photo against two references far from it along the route: too few votes
    q = int(ref_map.image_ids[0])
    far = SurfBackend().prepare(ref_map, np.asarray(ref_map.image_ids)[-2:])
    judged = far.judge_map_image(q)
    best = judged.verdict.evidence["best"]
    assert best == judged.scores.max() < MIN_MATCHES
    assert judged.verdict.reason == f"best has {best:.0f} < {MIN_MATCHES} matches"
    strict = SurfBackend(SurfMatchConfig(min_matches=10**6)).prepare(ref_map)
    assert not strict.judge_map_image(q).verdict.ok
    assert (
        SurfBackend(SurfMatchConfig(min_matches=1)).prepare(ref_map).judge_map_image(q).verdict.ok
    )
    with pytest.raises(ValueError, match="min_features"):
        SurfMatchConfig(min_features=0)


def test_one_table_picks_the_localizer(ref_map, small_map_dir) -> None:  # noqa: ANN001
    assert localizer_of("surf") is LOCALIZERS["surf"]
    assert all(localizer_of(n) is localize_scored for n in backend_names() if n not in LOCALIZERS)
    with pytest.raises(ValueError, match="valid backends: surf, icp_bp, emd"):
        localizer_of("sift")
    gray = _gray(small_map_dir, ref_map, 7)
    for name in backend_names():
        result = localize(ref_map, gray, k=2, backend=name)
        assert result.backend == name and result.localized
        assert result.matches[0].image_id == int(ref_map.image_ids[7])
