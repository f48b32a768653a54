"""The motion model: routes from a map's positions, shifts along them, one prediction step."""

from __future__ import annotations

import numpy as np
import pytest

from app.localize.tracking.motion import (
    MotionConfig,
    build_route,
    odometry_steps,
    predict,
    shift,
    shift_each,
    velocity_transition,
)


def line(n: int, step: float = 2.0) -> np.ndarray:
    return np.c_[np.arange(n) * step, np.zeros((n, 2))]


def test_routes_break_at_long_steps_and_rounds() -> None:
    pos = np.r_[line(5), line(3) + [100.0, 0, 0], line(4) + [0.0, 1.0, 0]]
    rounds = np.r_[np.ones(8), 2 * np.ones(4)]
    route = build_route(pos, rounds)
    assert route.spacing == pytest.approx(2.0)
    assert route.segment.tolist() == [0] * 5 + [1] * 3 + [2] * 4
    np.testing.assert_allclose(route.direction[4], [1, 0, 0])  # a segment's end looks back
    np.testing.assert_allclose(route.step, 2.0)
    # neighbours within 1.5 spacings, across rounds too: row 8 (second round) sees row 0
    assert set(route.near[8].indices) == {0, 1, 9}
    np.testing.assert_allclose(np.asarray(route.near.sum(axis=1)).ravel(), 1.0)
    assert set(route.within(1.0)[2].indices) == {1, 2, 3, 10}


def test_shifts_move_mass_along_a_segment_and_drop_what_leaves_it() -> None:
    seg = np.array([0, 0, 0, 0, 1, 1])
    b = np.array([0.0, 1.0, 0.0, 0.0, 0.5, 0.0])
    np.testing.assert_allclose(shift(b, 1.0, seg), [0, 0, 1, 0, 0, 0.5])
    np.testing.assert_allclose(shift(b, 0.25, seg), [0, 0.75, 0.25, 0, 0.375, 0.125])
    np.testing.assert_allclose(shift(b, -1.0, seg), [1, 0, 0, 0, 0, 0])  # row 4 left its segment
    np.testing.assert_allclose(shift(b, 3.0, seg), 0.0)
    each = shift_each(b, np.array([0, 1.5, 0, 0, 0.5, 0]), seg)
    np.testing.assert_allclose(each, [0, 0, 0.5, 0.5, 0.25, 0.25])


def test_prediction_keeps_a_distribution() -> None:
    route = build_route(line(30))
    config = MotionConfig()
    v = len(config.velocities)
    b = np.zeros((v, 30))
    b[config.velocities.index(1.0), 10] = 1.0
    p, kept = predict(route, b, config)
    assert kept == pytest.approx(1.0)  # nothing ran past an end from row 10
    assert p.sum() == pytest.approx(1.0)
    place = p.sum(axis=0)
    assert int(np.argmax(place)) == 11
    assert place.min() >= config.jump / (v * 30) * 0.99  # a kidnap can land anywhere
    # odometry of 3 spacings forward moves the mass 3 references on
    q, _ = predict(route, b, config, odometry=np.array([6.0, 0.0, 0.0]))
    assert int(np.argmax(q.sum(axis=0))) == 13
    np.testing.assert_allclose(odometry_steps(route, np.array([-4.0, 0, 0])), -2.0)
    t = velocity_transition(4, 0.1)
    np.testing.assert_allclose(t.sum(axis=1), 1.0)
    with pytest.raises(ValueError):
        MotionConfig(jump=1.0)
