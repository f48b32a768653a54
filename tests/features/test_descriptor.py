"""Descriptor internals: resampling weights against OpenCV's INTER_AREA, weights, levels."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from app.features.descriptor import _bands, block_means, descriptor_weights, sampling_plan
from app.features.orientation import disc_samples, gaussian_kernel


@pytest.mark.parametrize("src", [13, 21, 25, 42, 61, 63, 97, 150])
def test_bands_reproduce_cv2_inter_area(src):
    """Resampling a random row by our weights equals cv2.resize(INTER_AREA) up to rounding."""
    rng = np.random.default_rng(src)
    row = rng.integers(0, 256, (1, src), dtype=np.uint8)
    expected = cv2.resize(row, (21, 1), interpolation=cv2.INTER_AREA)[0].astype(np.float64)
    lo, n, w = _bands(src, 21)
    ours = np.array([(w[c, : n[c]] * row[0, lo[c] : lo[c] + n[c]]).sum() for c in range(21)])
    np.testing.assert_allclose(ours, expected, atol=1.0)
    assert np.abs(ours - expected).mean() < 0.3


def test_gaussian_weights_are_normalised_and_symmetric():
    g = gaussian_kernel(20, 3.3)
    np.testing.assert_allclose(g.sum(), 1.0, rtol=1e-6)
    np.testing.assert_allclose(g, g[::-1])
    x = np.arange(20) - 9.5
    formula = np.exp(-(x**2) / (2 * 3.3**2))
    np.testing.assert_allclose(g, formula / formula.sum(), rtol=0.02)
    w = descriptor_weights()
    assert w.shape == (20, 20) and w.argmax() in (189, 190, 209, 210)


def test_orientation_disc_has_113_samples():
    offsets, weights = disc_samples()
    assert offsets.shape == (113, 2)  # grid points with x^2 + y^2 <= 36
    assert ((offsets**2).sum(axis=1) <= 36).all()
    assert weights.argmax() == np.flatnonzero((offsets == 0).all(axis=1))[0]


def test_block_means_and_sampling_plan():
    img = np.arange(64, dtype=np.uint8).reshape(8, 8)
    np.testing.assert_allclose(block_means(img, 2)[0, 0], (0 + 1 + 8 + 9) / 4)
    level, samples, spacing = sampling_plan(np.array([12.0, 20.0, 120.0, 400.0], np.float32))
    assert level[0] == 0 and level[1] == 0  # small windows are sampled at every pixel
    assert (level[2:] > 0).all()
    assert (samples[2:] >= 42).all()  # at least two samples per patch cell
    win = (21 * np.float32(1.2) * np.array([120.0, 400.0], np.float32) / 9).astype(int)
    np.testing.assert_allclose(samples[2:] * spacing[2:] * 2.0 ** level[2:], win, rtol=1e-5)
