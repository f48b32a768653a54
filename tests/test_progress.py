"""Progress reports: counts, rate and time left, every 10 % or 5 s, on a bar or in a log."""

from __future__ import annotations

import logging

import pytest

from app.progress import Reporter, Stage, both, duration


class Clock:
    """A clock that moves only when told to."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_durations_read_as_a_person_would() -> None:
    assert [duration(s) for s in (0.4, 8, 59.6, 125, 3600 + 3 * 60 + 10)] == [
        "0 s", "8 s", "1 min 00 s", "2 min 05 s", "1 h 03 min"
    ]  # fmt: skip


def test_a_stage_logs_every_tenth_with_the_time_left(caplog: pytest.LogCaptureFixture) -> None:
    clock = Clock()
    stage = Stage("extract", "photo", log=logging.getLogger("t"), label="map: ", clock=clock)
    with caplog.at_level(logging.INFO, logger="t"):
        for done in range(1, 101):
            stage(done, 100)
            clock.t += 0.4  # 2.5 photos a second
    lines = [r.getMessage() for r in caplog.records]
    assert lines[0] == "map: extract: 1/100 photos (1 %)"  # no rate from a single report
    assert lines[1] == "map: extract: 11/100 photos (11 %), 2.5 photos/s, about 36 s left"
    assert len(lines) == 11 and lines[-1] == "map: extract: 100 photos done in 40 s"
    stage(100, 100)  # a report after the end is ignored
    assert len(caplog.records) == 11


def test_a_slow_stage_logs_every_five_seconds(caplog: pytest.LogCaptureFixture) -> None:
    clock = Clock()
    stage = Stage("index", "descriptor", log=logging.getLogger("t"), clock=clock)
    with caplog.at_level(logging.INFO, logger="t"):
        for done in range(0, 1000, 10):  # 1 % per 2 s: the 5 s rule comes first
            stage(done, 1000)
            clock.t += 2.0
    times = [r.getMessage() for r in caplog.records]
    assert len(times) == 34  # the first report, then every third one (6 s > 5 s)
    assert times[0] == "index: 0/1000 descriptors (0 %)"
    assert times[1] == "index: 30/1000 descriptors (3 %), 5.0 descriptors/s, about 3 min 14 s left"


def test_a_reporter_with_nowhere_to_report_makes_no_stage() -> None:
    assert Reporter().stage("render", "photo") is None
    seen: list[tuple[int, int]] = []
    call = both(None, lambda d, t: seen.append((d, t)), None)
    assert call is not None and both(None, None) is None
    call(3, 4)
    assert seen == [(3, 4)]


def test_a_started_stage_counts_its_time_from_the_start(caplog: pytest.LogCaptureFixture) -> None:
    clock = Clock()
    stage = Stage("render", "photo", log=logging.getLogger("t"), clock=clock).start()
    clock.t += 3.0  # starting the workers: not part of the rate
    with caplog.at_level(logging.INFO, logger="t"):
        for done in range(1, 11):
            stage(done, 10)
            clock.t += 1.0
    lines = [r.getMessage() for r in caplog.records]
    assert lines[5] == "render: 6/10 photos (60 %), 1.0 photos/s, about 4 s left"
    assert lines[-1] == "render: 10 photos done in 12 s"


def test_a_burst_right_after_the_first_report_is_not_taken_for_the_rate(
    caplog: pytest.LogCaptureFixture,
) -> None:
    clock = Clock()
    stage = Stage("extract", "photo", log=logging.getLogger("t"), clock=clock).start()
    clock.t += 4.0  # the workers start, then the first photos come at once
    with caplog.at_level(logging.INFO, logger="t"):
        stage(1, 60)
        clock.t += 0.01
        stage(7, 60)
    assert caplog.records[1].getMessage() == (
        "extract: 7/60 photos (11 %), 1.7 photos/s, about 30 s left"  # 7 in 4.01 s
    )
