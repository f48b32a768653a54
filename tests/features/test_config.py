"""SurfConfig: OpenCV's defaults and validation with messages naming what is allowed."""

from __future__ import annotations

import pytest

from app.features import SurfConfig


def test_defaults_are_opencvs():
    c = SurfConfig()
    assert (c.hessian_threshold, c.n_octaves, c.n_octave_layers) == (100.0, 4, 3)
    assert (c.extended, c.upright, c.max_keypoints) == (False, False, None)
    assert c.descriptor_size == 64
    assert SurfConfig(extended=True).descriptor_size == 128


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"hessian_threshold": -1.0}, "hessian_threshold"),
        ({"hessian_threshold": float("nan")}, "hessian_threshold"),
        ({"hessian_threshold": "100"}, "hessian_threshold"),
        ({"n_octaves": 0}, "n_octaves"),
        ({"n_octaves": 2.5}, "n_octaves"),
        ({"n_octave_layers": 0}, "n_octave_layers"),
        ({"extended": 1}, "extended"),
        ({"upright": "yes"}, "upright"),
        ({"max_keypoints": 0}, "max_keypoints"),
        ({"max_keypoints": True}, "max_keypoints"),
    ],
)
def test_invalid_values_raise_naming_the_field(kwargs, message):
    with pytest.raises(ValueError, match=message):
        SurfConfig(**kwargs)


def test_is_frozen():
    with pytest.raises(AttributeError):
        SurfConfig().n_octaves = 2  # type: ignore[misc]
