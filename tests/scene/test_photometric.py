"""The scene's photometric jitter: configurable per render, 0 turns it off, nothing else moves."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import scipy.io

from app.cli import main as cli_main
from app.scene import PRESETS
from app.scene.render import develop


def _photo(scene: Path, seq: int) -> np.ndarray:
    img = cv2.imread(str(scene / "images" / f"{seq:04d}.png"), cv2.IMREAD_GRAYSCALE)
    assert img is not None
    return img.astype(np.float64)


def test_develop_without_jitter_keeps_the_tone() -> None:
    clean = np.full((40, 40, 3), 120.0)
    means = []
    for seed in range(8):
        off = develop(clean, np.random.default_rng(seed), 0.0, (3.0, 3.0), (0.3, 0.3), 0.0, 0.0)
        on = develop(clean, np.random.default_rng(seed), 0.15, (3.0, 3.0), (0.3, 0.3))
        assert abs(off.mean() - 120.0) < 0.5  # only the noise is left
        means.append(on.mean())
        # the same draws: off and on differ by a tone curve, not by their noise pattern
        for c in range(3):
            assert np.corrcoef(off[..., c].ravel(), on[..., c].ravel())[0, 1] > 0.95
    assert np.ptp(means) > 5.0  # the jittered gain moves the brightness photo by photo


def test_jitter_off_render_changes_only_the_tone(
    small_scene_dir: Path, small_scene_flat_dir: Path
) -> None:
    on = json.loads((small_scene_dir / "scene.json").read_text())
    off = json.loads((small_scene_flat_dir / "scene.json").read_text())
    preset = PRESETS["small"]
    assert on["photometric"] == {"exposure": preset.exposure, "gamma": preset.gamma,
                                 "white_balance": preset.white_balance}  # fmt: skip
    assert off["photometric"] == {"exposure": 0.0, "gamma": 0.0, "white_balance": 0.0}
    assert on["n_images"] == off["n_images"] and on["n_points"] == off["n_points"]
    assert (small_scene_dir / "poses.csv").read_bytes() == (
        small_scene_flat_dir / "poses.csv"
    ).read_bytes()
    for name in ("points3D", "observations"):
        a = scipy.io.loadmat(str(small_scene_dir / f"{name}.mat"))[name]
        b = scipy.io.loadmat(str(small_scene_flat_dir / f"{name}.mat"))[name]
        np.testing.assert_array_equal(a, b)
    ratios = []
    for seq in range(1, on["n_images"] + 1, 4):
        a, b = _photo(small_scene_dir, seq), _photo(small_scene_flat_dir, seq)
        assert not np.array_equal(a, b)
        assert np.corrcoef(a.ravel(), b.ravel())[0, 1] > 0.97  # same view, noise and blur
        ratios.append(a.mean() / b.mean())
    assert 0.75 < min(ratios) and max(ratios) < 1.3
    assert np.std(ratios) > 0.03  # the jitter is there photo by photo, and only in one render


def test_cli_rejects_a_jitter_out_of_range(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "scene"
    code = cli_main(["scene", "render", "--out", str(out), "--preset", "small",
                     "--exposure-jitter", "1.5", "--quiet"])  # fmt: skip
    assert code == 2
    assert "exposure jitter must be in [0, 1)" in capsys.readouterr().out
    assert not out.exists()
