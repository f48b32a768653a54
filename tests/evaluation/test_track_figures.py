"""The session figures computed from answers: recall, precision, kidnapping, lost."""

from __future__ import annotations

import numpy as np
import pytest

from app.evaluation.track import (
    TrackedFrame,
    kidnap_figures,
    kidnap_order,
    lost_figures,
    track_figures,
)


def frame(track_x: float | None, localized: bool, frame_x: float | None = None) -> TrackedFrame:
    def at(x: float | None) -> np.ndarray | None:
        return None if x is None else np.array([x, 0.0, 0.0])

    return TrackedFrame(at(frame_x), frame_x is not None, at(track_x), localized, 0.5, 1.0)


def test_recall_and_precision_judge_the_tracked_reference() -> None:
    truth = np.c_[np.arange(6.0), np.zeros((6, 2))]
    frames = [
        frame(0.0, False, 40.0),  # right, not localized
        frame(3.0, True, 1.0),  # 2 away: right at tolerance 2
        frame(5.0, True, 9.0),  # 3 away: wrong and localized
        frame(None, False, None),  # no answer at all
        frame(4.0, True, 4.0),
        frame(5.0, True, 5.0),
    ]
    r = track_figures(frames, truth, 2.0)
    assert r["track_recall_at_1"] == pytest.approx(4 / 6)
    assert r["track_localized"] == 4 and r["track_localized_correct"] == 3
    assert r["track_precision"] == pytest.approx(3 / 4)
    assert r["track_localized_recall"] == pytest.approx(3 / 6)
    assert r["session_recall_at_1"] == pytest.approx(3 / 6)
    # every frame says 0.5, four of six are right: |4/6 - 0.5| in the one bin used
    assert r["track_ece"] == pytest.approx(4 / 6 - 0.5)
    assert r["track_wrong_frames"] == [2, 3]
    with pytest.raises(ValueError, match="answers"):
        track_figures(frames[:2], truth, 2.0)


def test_no_localized_answer_has_no_precision() -> None:
    truth = np.zeros((2, 3))
    assert track_figures([frame(0.0, False)] * 2, truth, 1.0)["track_precision"] is None


def test_kidnap_order_is_the_first_half_then_the_last_fifth() -> None:
    order, jump = kidnap_order(100)
    assert order[:jump] == list(range(50)) and order[jump:] == list(range(80, 100))
    order, jump = kidnap_order(13)
    assert order == list(range(6)) + list(range(11, 13)) and jump == 6


def test_kidnap_counts_frames_until_right_and_until_right_for_good() -> None:
    truth = np.c_[np.arange(80.0, 86.0), np.zeros((6, 2))]
    xs = [30.0, 81.0, 20.0, 83.0, 84.0, 85.0]
    after = [frame(x, i == 2) for i, x in enumerate(xs)]
    r = kidnap_figures(after, truth, 2.0)
    assert r["kidnap_frames_to_right"] == 1
    assert r["kidnap_frames_to_stay_right"] == 3
    assert r["kidnap_wrong_localized"] == 1
    never = kidnap_figures([frame(0.0, True)] * 6, truth, 2.0)
    assert never["kidnap_frames_to_right"] is None and never["kidnap_frames_to_stay_right"] is None


def test_lost_counts_frames_until_not_localized_for_good() -> None:
    away = [frame(1.0, flag) for flag in (True, False, True, False, False)]
    r = lost_figures(away, [frame(1.0, False), frame(2.0, True)])
    assert r["lost_outside_photos"] == 5 and r["lost_localized"] == 2
    assert r["lost_frames"] == 3
    assert r["outside_fresh_localized"] == 1
    assert lost_figures([frame(1.0, False)])["lost_frames"] == 0
    assert lost_figures([frame(1.0, True)])["lost_frames"] is None
