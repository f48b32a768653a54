"""How a map's photos are described: the detector field, its presets, and XFeat's keypoints in
pixels of the photo whatever its working size."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.describe.config import ExtractConfig, preset_config
from app.describe.extract import describe_gray
from app.features.xfeat import detect_and_describe_xfeat


def test_detector_is_checked_and_kept_in_the_manifest() -> None:
    with pytest.raises(ValueError, match="detector must be one of surf, xfeat"):
        ExtractConfig(detector="orb")
    with pytest.raises(ValueError, match="64-D"):
        ExtractConfig(detector="xfeat", extended=True)
    xfeat = preset_config("xfeat")
    assert (xfeat.detector, xfeat.clahe_clip, xfeat.max_keypoints) == ("xfeat", 0.0, 1000)
    assert ExtractConfig.from_json(xfeat.to_json()) == xfeat
    older = {k: v for k, v in preset_config("robust").to_json().items() if k != "detector"}
    assert ExtractConfig.from_json(older).detector == "surf"  # maps made before XFeat


def test_every_detector_has_its_recognition_settings() -> None:
    """A detector is one table entry here and one in place recognition's table."""
    from app.describe.config import DETECTORS
    from app.localize.place.settings import RECOGNITION

    assert set(RECOGNITION) == set(DETECTORS)
    for name, det in DETECTORS.items():
        # a detector without a keypoint scale has its zoom read from the inliers' spread
        assert RECOGNITION[name].zoom_cue == ("size" if det.scale else "spread")


def test_xfeat_keypoints_are_in_pixels_of_the_photo(surf_reference: Path) -> None:
    photo = cv2.imread(str(surf_reference / "images" / "graf1.png"), cv2.IMREAD_GRAYSCALE)
    config = dataclasses.replace(preset_config("xfeat"), working_width=400, max_keypoints=300)
    f = describe_gray(photo, config)
    assert (f.width, f.height) == (photo.shape[1], photo.shape[0])
    assert len(f.xy) == 300 and f.hog is not None
    # the same network on the photo resized to the working width, carried back to its pixels
    work = cv2.resize(photo, (400, 320), interpolation=cv2.INTER_AREA)
    own = detect_and_describe_xfeat(work, 300)
    scale = np.array([photo.shape[1] / 400, photo.shape[0] / 320], np.float32)
    np.testing.assert_allclose(f.xy, (own.xy + 0.5) * scale - 0.5, atol=1e-3)
    np.testing.assert_allclose(f.descriptors, own.descriptors, atol=1e-6)
    assert f.size[0] == pytest.approx(own.size[0] * scale[0])


def test_thumbnails_however_many_do_not_shrink_the_working_width() -> None:
    from app.describe.config import RECOGNITION_WIDTH, preset_config, resolve_working_width

    robust = preset_config("robust")
    # a majority of 64-pixel thumbnails (the median) beside real photos: still 640
    widths = [64] * 70 + [960] * 30
    assert resolve_working_width(robust, widths, 0).working_width == RECOGNITION_WIDTH
    # a minority of small photos among large ones: 640 too
    assert resolve_working_width(robust, [320] * 3 + [960] * 97, 0).working_width == 640
    # every photo narrower than 640: the widest, never enlarged past what any photo has
    assert resolve_working_width(robust, [64] * 9 + [320], 0).working_width == 320
    # a pose map keeps its photos' own width above the floor, and thumbnails do not lower it
    assert resolve_working_width(robust, [1536] * 10, 10).working_width == 1536
    assert resolve_working_width(robust, [64] * 60 + [1536] * 40, 40).working_width == 640
    # an explicit width is kept as it is
    fixed = dataclasses.replace(robust, working_width=800)
    assert resolve_working_width(fixed, [64] * 10, 0).working_width == 800


def test_photos_far_below_the_working_width_are_named_in_a_warning() -> None:
    from app.describe.config import narrow_photos_warning

    assert narrow_photos_warning([640, 960, 500], 640) is None
    assert narrow_photos_warning([64], None) is None
    text = narrow_photos_warning([64] * 70 + [960] * 30, 640)
    assert text is not None and "70 of 100 photos" in text and "64 px" in text
