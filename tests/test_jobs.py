"""The in-process job runner: states, progress, results, errors, files."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest

from app.errors import InvalidSource, NotFound
from app.jobs import JobRunner


def test_job_succeeds_with_progress_and_files(tmp_path: Path) -> None:
    runner = JobRunner(tmp_path)
    gate, submitted = threading.Event(), threading.Event()
    seen: list[float] = []

    def work(progress, files: Path) -> dict[str, int]:
        submitted.wait(10)
        progress(0.5)
        seen.append(runner.get(job.id).progress)
        gate.wait(10)
        (files / "out.txt").write_text("done")
        return {"answer": 42}

    job = runner.submit("demo", work)
    submitted.set()
    assert job.files_dir.parent == tmp_path
    for _ in range(1000):
        if seen:
            break
        threading.Event().wait(0.01)
    running = runner.get(job.id)
    assert running.state == "running" and running.progress == 0.5 and running.finished is None
    gate.set()
    done = runner.wait(job.id, timeout=10)
    assert done.state == "succeeded" and done.progress == 1.0
    assert done.result == {"answer": 42} and done.error is None
    assert (done.files_dir / "out.txt").read_text() == "done"


@pytest.mark.parametrize(
    ("exc", "words"),
    [(InvalidSource("image 'a.png' not found"), "image 'a.png' not found"),
     (ZeroDivisionError("division by zero"), "ZeroDivisionError: division by zero")],
)  # fmt: skip
def test_job_failure_keeps_the_message(tmp_path: Path, exc: Exception, words: str) -> None:
    runner = JobRunner(tmp_path)

    def work(progress, files):
        raise exc

    done = runner.wait(runner.submit("bad", work).id, timeout=10)
    assert done.state == "failed" and done.error == words and done.result is None


def test_progress_is_clamped(tmp_path: Path) -> None:
    runner = JobRunner(tmp_path)
    values: list[float] = []
    submitted = threading.Event()

    def work(progress, files):
        submitted.wait(10)
        progress(7.0)
        values.append(runner.get(job.id).progress)
        progress(-1.0)
        values.append(runner.get(job.id).progress)

    job = runner.submit("clamp", work)
    submitted.set()
    runner.wait(job.id, timeout=10)
    assert values == [1.0, 0.0]


def test_unknown_job(tmp_path: Path) -> None:
    with pytest.raises(NotFound, match="no job"):
        JobRunner(tmp_path).get("nope")
