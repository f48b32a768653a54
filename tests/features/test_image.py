"""to_gray: the dtype rule and the inputs that must be refused."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from app.errors import InvalidImage
from app.features import detect_and_describe, to_gray


@pytest.fixture
def bgr() -> np.ndarray:
    return np.random.default_rng(1).integers(0, 256, (24, 32, 3), dtype=np.uint8)


def test_uint8_passes_through_unchanged(bgr):
    gray = bgr[:, :, 0]
    out = to_gray(gray)
    assert out.dtype == np.uint8 and out.flags.c_contiguous
    np.testing.assert_array_equal(out, gray)


def test_bgr_and_bgra_convert_like_cvtcolor(bgr):
    np.testing.assert_array_equal(to_gray(bgr), cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY))
    bgra = np.dstack([bgr, np.full(bgr.shape[:2], 7, np.uint8)])
    np.testing.assert_array_equal(to_gray(bgra), cv2.cvtColor(bgra, cv2.COLOR_BGRA2GRAY))
    np.testing.assert_array_equal(to_gray(bgr[:, :, :1]), bgr[:, :, 0])


def test_dtype_rule(bgr):
    gray = bgr[:, :, 1]
    np.testing.assert_array_equal(to_gray(gray.astype(np.float64) / 255.0), gray)
    np.testing.assert_array_equal(to_gray(gray.astype(np.float32) / 255.0), gray)
    np.testing.assert_array_equal(to_gray(gray.astype(np.uint16) * 257), gray)
    np.testing.assert_array_equal(to_gray(gray.astype(np.int32)), gray)
    np.testing.assert_array_equal(to_gray(gray > 127), (gray > 127).astype(np.uint8) * 255)


@pytest.mark.parametrize(
    "bad",
    [
        np.zeros(10, np.uint8),  # 1-D
        np.zeros((4, 4, 3, 2), np.uint8),  # 4-D
        np.zeros((0, 5), np.uint8),  # empty
        np.zeros((5, 5, 2), np.uint8),  # two channels
        np.full((5, 5), np.nan),  # NaN
        np.full((5, 5), 2.0),  # float outside [0, 1]
        np.full((5, 5), 300, np.int32),  # integer outside 0..255
        np.zeros((5, 5), np.complex64),  # unsupported dtype
        [[0, 1], [2, 3]],  # not an array
    ],
)
def test_bad_inputs_raise_value_error(bad):
    with pytest.raises(InvalidImage):
        to_gray(bad)
    with pytest.raises(ValueError):
        detect_and_describe(bad)
