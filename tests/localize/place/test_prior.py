"""A localization prior (app.localize.place.prior): only references within the radius are
candidates, the answer never names another, and the same answer as without it where the
radius holds the right place."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from app.geo import GeoOrigin
from app.localize import localize
from app.localize.place import candidates as candidates_module
from app.localize.place.prior import Prior, prior_of, prior_radius, session_prior
from app.maps.store import open_map


def _photo(map_dir: Path, name: str) -> np.ndarray:
    gray = cv2.imread(str(map_dir / "images" / name), cv2.IMREAD_GRAYSCALE)
    assert gray is not None
    return gray


def _distances(result: object, centre: np.ndarray) -> np.ndarray:
    return np.array([np.linalg.norm(m.position - centre) for m in result.matches])  # type: ignore[attr-defined]


def test_the_right_place_inside_the_radius(small_map_dir: Path) -> None:
    ref_map = open_map(small_map_dir)
    rec = ref_map.image(int(ref_map.image_ids[11]))
    gray = _photo(small_map_dir, rec.name)
    free = localize(ref_map, gray, k=4)
    prior = Prior(rec.position + [1.0, 0.0, 0.0], 6.0)
    near = localize(ref_map, gray, k=20, prior=prior)
    assert near.localized and near.matches[0].image_id == free.matches[0].image_id == rec.id
    assert (_distances(near, prior.centre) <= 6.0).all()
    inside = prior.contains(ref_map.positions)
    assert len(near.matches) == min(20, int(inside.sum()))  # k asks more than the ball holds
    ev = near.evidence
    assert ev is not None and ev.n == len(ref_map.image_ids)  # evidence over every reference
    assert inside[ev.shortlist].all()
    assert (ev.votes[~inside] == 0).all()  # type: ignore[index]
    assert ev.scores[~inside].max() <= ev.scores[inside].min() + 1e-12


def test_never_a_reference_outside_the_radius(small_map_dir: Path) -> None:
    ref_map = open_map(small_map_dir)
    rec = ref_map.image(int(ref_map.image_ids[11]))
    gray = _photo(small_map_dir, rec.name)
    far = ref_map.image(int(ref_map.image_ids[40]))  # another part of the route
    prior = Prior(far.position, 4.0)
    result = localize(ref_map, gray, k=10, prior=prior)
    assert result.matches and (_distances(result, far.position) <= 4.0).all()
    assert rec.id not in [m.image_id for m in result.matches]


def test_many_candidates_search_the_whole_index(
    small_map_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    ref_map = open_map(small_map_dir)
    rec = ref_map.image(int(ref_map.image_ids[11]))
    gray = _photo(small_map_dir, rec.name)
    prior = Prior(rec.position, 10.0)
    exact = localize(ref_map, gray, k=10, prior=prior)
    monkeypatch.setattr(candidates_module, "PRIOR_EXACT_LIMIT", 0)  # the other path
    indexed = localize(ref_map, gray, k=10, prior=prior)
    assert indexed.matches[0].image_id == exact.matches[0].image_id == rec.id
    assert (_distances(indexed, rec.position) <= 10.0).all()


def test_an_empty_ball_is_a_refusal(small_map_dir: Path) -> None:
    ref_map = open_map(small_map_dir)
    rec = ref_map.image(int(ref_map.image_ids[11]))
    result = localize(ref_map, _photo(small_map_dir, rec.name), prior=Prior([1e5, 0, 0], 1.0))
    assert not result.localized and result.matches == ()
    assert "no reference of the map lies within 1 of (100000, 0, 0)" in (result.reason or "")
    with pytest.raises(ValueError, match="needs backend surf"):
        localize(ref_map, _photo(small_map_dir, rec.name), backend="emd", prior=Prior([0, 0, 0], 1))


def test_horizontal_distance() -> None:
    p = Prior(np.zeros(3), 1.0, horizontal=True)
    assert p.contains(np.array([[0.5, 0.5, 100.0], [1.0, 0.5, 0.0]])).tolist() == [True, False]
    assert Prior(np.zeros(3), 1.0).contains(np.array([[0.5, 0.5, 100.0]])).tolist() == [False]


class _Geo:
    meta = {"geo_origin": GeoOrigin(-27.4775, 153.028, 20.0).to_meta()}


class _Plain:
    meta: dict = {}


def test_prior_of_the_query_parameters() -> None:
    assert prior_of(_Plain(), None, None) is None  # type: ignore[arg-type]
    p = prior_of(_Plain(), "1, 2,3", 5.0)  # type: ignore[arg-type]
    assert p is not None and p.centre.tolist() == [1, 2, 3] and not p.horizontal
    g = prior_of(_Geo(), None, 30.0, lat=-27.4775 + 1e-4, lon=153.028)  # type: ignore[arg-type]
    assert g is not None and g.horizontal and g.centre[1] == pytest.approx(11.08, abs=0.05)
    bad = [
        ("1,2", 1.0, None, None, "three finite numbers"),
        ("a,b,c", 1.0, None, None, "three finite numbers"),
        ("1,2,nan", 1.0, None, None, "three finite numbers"),
        ("1,2,3", None, None, None, "needs radius"),
        (None, 1.0, None, None, "radius needs near"),
        ("1,2,3", 1.0, 1.0, 2.0, "not both"),
        (None, 1.0, 1.0, None, "go together"),
        ("1,2,3", -1.0, None, None, "radius must be"),
    ]
    for near, radius, lat, lon, message in bad:
        with pytest.raises(ValueError, match=message):
            prior_of(_Geo(), near, radius, lat, lon)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="no geodetic origin"):
        prior_of(_Plain(), None, 5.0, lat=1.0, lon=2.0)  # type: ignore[arg-type]


def test_a_sure_session_gives_a_prior() -> None:
    assert session_prior(np.zeros(3), 0.5, 10.0) is None
    p = session_prior(np.ones(3), 0.95, prior_radius(1.2))
    assert p is not None and p.radius == pytest.approx(12.0) and not p.compare
    assert prior_radius(0.01) == 1.0


def test_a_prior_that_only_verifies_keeps_the_appearance_of_every_reference(
    small_map_dir: Path,
) -> None:
    """A session's prior (compare False): the photo is compared with the whole map as
    without a prior, so its appearance over every reference is the same; the prior's best
    places are verified beside the map's, and when the photo verifies better outside the
    ball it is not localized, and the answer still names references within it alone."""
    ref_map = open_map(small_map_dir)
    rec = ref_map.image(int(ref_map.image_ids[11]))
    gray = _photo(small_map_dir, rec.name)
    free = localize(ref_map, gray, k=4)
    far = ref_map.image(int(ref_map.image_ids[40]))
    prior = Prior(far.position, 4.0, compare=False)
    only = localize(ref_map, gray, k=10, prior=prior, with_pose=False)
    assert free.evidence is not None and only.evidence is not None
    np.testing.assert_allclose(only.evidence.scores, free.evidence.scores)
    inside = prior.contains(ref_map.positions)
    assert inside[only.evidence.shortlist].any() and not inside[only.evidence.shortlist].all()
    assert only.matches and (_distances(only, far.position) <= 4.0).all()
    assert not only.localized and "outside the prior" in (only.reason or "")
    posed = localize(ref_map, gray, k=10, prior=prior, with_pose=True)
    assert not posed.localized and posed.pose is None  # a pose off the prior is no answer
    assert "outside the prior" in (posed.reason or "")
    assert not inside[only.evidence.winner]  # the track still reads where the photo is
    near = localize(ref_map, gray, k=4, prior=Prior(rec.position, 4.0, compare=False))
    assert near.localized and near.matches[0].image_id == free.matches[0].image_id


def test_a_wide_prior_compares_its_best_by_appearance(small_map_dir: Path) -> None:
    """A prior holding more references than a first stage's shortlist: the photo's local
    features are searched over the prior's ``first_stage`` best of each condition by
    whole-image likeness, and the right place is still among them and answers."""
    from app.localize.place.candidates import prior_best
    from app.localize.place.references import references
    from app.localize.place.settings import recognition_config

    ref_map = open_map(small_map_dir)
    rec = ref_map.image(int(ref_map.image_ids[11]))
    gray = _photo(small_map_dir, rec.name)
    cfg = recognition_config(ref_map)
    refs = references(ref_map)
    prior = Prior(rec.position, 1e6)  # the whole map
    inside = np.flatnonzero(prior.contains(ref_map.positions))
    assert len(inside) > 2 * cfg.first_stage  # wide enough to be cut
    wide = localize(ref_map, gray, k=10, prior=prior)
    assert wide.localized and wide.matches[0].image_id == rec.id
    ev = wide.evidence
    assert ev is not None and ev.votes is not None
    compared = np.flatnonzero(ev.votes > 0)
    per_condition = np.bincount(refs.conditions[compared])
    assert per_condition.max() <= cfg.first_stage
    assert np.isin(ev.shortlist, compared).sum() >= 1
    row = int(np.flatnonzero(refs.image_ids == rec.id)[0])
    assert row in compared
    # the cut is by whole-image likeness alone: a prior already small is left whole
    small = inside[: cfg.first_stage]
    none = np.zeros((0, 64), np.float32)
    assert prior_best(ref_map, refs, small, none, None, None, cfg).tolist() == small.tolist()
