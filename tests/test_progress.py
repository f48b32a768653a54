"""Progress reports: counts, rate and time left, every 10 % or 5 s, on a bar or in a log."""

from __future__ import annotations

import logging

import pytest

from app.progress import Plan, Reporter, Stage, both, duration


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
        stage(7, 60)  # six more in 10 ms: no rate yet
        clock.t += 2.0
        stage(13, 60)
    lines = [r.getMessage() for r in caplog.records]
    assert lines[1] == "extract: 7/60 photos (11 %)"
    assert lines[2] == "extract: 13/60 photos (21 %), 6.0 photos/s, about 8 s left"  # 12 in 2 s


def test_no_time_left_is_told_from_the_first_item_alone(caplog: pytest.LogCaptureFixture) -> None:
    """A stage whose first photo comes after a slow start (workers starting, kernels
    loading) told "about 3 h 37 min left" for a stage that took 52 s: the time left waits
    for a few photos timed after the first."""
    clock = Clock()
    stage = Stage("extract", "photo", log=logging.getLogger("t"), clock=clock,
                  every_fraction=0.001).start()  # fmt: skip
    clock.t += 27.0  # start-up
    with caplog.at_level(logging.INFO, logger="t"):
        for done in range(1, 479):
            stage(done, 478)
            clock.t += 0.05
    lines = [r.getMessage() for r in caplog.records]
    told = [line for line in lines if " left" in line]
    assert "left" not in "".join(lines[:3])
    assert told and all(" h " not in line for line in told)
    assert told[0].endswith("20.0 photos/s, about 23 s left")  # 20 photos a second, as they came


def test_a_watch_sees_every_report_and_every_note() -> None:
    seen: list[tuple[str, float | None, str]] = []
    report = Reporter(label="map: ", watch=lambda *a: seen.append(a))
    stage = report.stage("extract", "photo")
    assert stage is not None
    stage(1, 4)
    stage(4, 4)
    report.note("calibrate: the map's own photos", "calibrate")
    assert [(s, f) for s, f, _ in seen] == [
        ("extract", 0.25),
        ("extract", 1.0),
        ("calibrate", None),
    ]
    assert seen[0][2] == "map: extract: 1/4 photos (25 %)" and seen[2][2].startswith("calibrate")


def test_a_plan_reports_progress_over_the_whole_job() -> None:
    told: list[tuple[float, str]] = []
    plan = Plan({"extract": 1, "index": 1, "calibrate": 2}, lambda f, s: told.append((f, s)))
    extract, index, calibrate = (plan.stage(s) for s in ("extract", "index", "calibrate"))
    assert told == []  # a stage reports from its first call on
    for done in range(11):
        extract(done, 10)
    assert told[-1] == (0.25, "extract")  # the extraction done is a quarter of the job
    index(500, 1000)
    assert told[-1] == (0.375, "index")
    calibrate(5, 5)
    assert told[-1] == (0.999, "calibrate")  # 1 only once the job says it is done
    extract(3, 10)  # a late report of an earlier stage does not take the job back
    assert told[-1][0] == 0.999
    plan.done()
    assert told[-1] == (1.0, "done")
    fractions = [f for f, _ in told]
    assert fractions == sorted(fractions)


def test_a_plan_refuses_shares_that_are_not_positive_and_unknown_stages() -> None:
    with pytest.raises(ValueError, match="positive"):
        Plan({"extract": 1, "index": 0}, lambda f, s: None)
    with pytest.raises(ValueError, match="the stages are"):
        Plan({"extract": 1}, lambda f, s: None).stage("calibrate")
