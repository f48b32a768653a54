"""A small in-process job runner: each job runs in its own thread and reports progress.

A job's function receives a progress callback ``progress(fraction, stage=None)`` (0..1 over
the whole job, and the name of the stage at work) and its own files directory, and returns
a JSON-able result; an exception becomes the job's error (its message, for a domain error
the message it was raised with). State goes queued -> running -> succeeded | failed.
"""

from __future__ import annotations

import tempfile
import threading
import time
import traceback
import uuid
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from app.errors import Conflict, NotFound, VprError

JobFn = Callable[[Callable[..., None], Path], Any]


@dataclass(frozen=True)
class Job:
    """A snapshot of one job's status."""

    id: str
    kind: str
    state: str  # queued | running | succeeded | failed
    progress: float  # 0..1 over the whole job
    stage: str | None  # the stage at work, when the job names its stages
    created: float  # Unix time
    finished: float | None
    result: Any
    error: str | None
    files_dir: Path
    map: str | None = None  # the map it works on, by its served name


class JobRunner:
    """Runs jobs in background threads; ``get`` returns consistent snapshots."""

    def __init__(
        self, root: Path | None = None, max_jobs: int = 100, one_at_a_time: tuple[str, ...] = ()
    ) -> None:
        if root is None:
            root = Path(tempfile.mkdtemp(prefix="vpr-jobs-"))
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self._jobs: dict[str, Job] = {}
        self._threads: dict[str, threading.Thread] = {}
        self._lock = threading.Lock()
        self._max_jobs = max_jobs
        self._single = frozenset(one_at_a_time)  # kinds of which one job runs at a time

    def submit(self, kind: str, fn: JobFn, map_name: str | None = None) -> Job:
        """Start ``fn(progress, files_dir)`` in a new thread (a job on map ``map_name``);
        returns the queued job.
        Conflict (with the running job's id) for a kind of ``one_at_a_time`` while one of
        that kind has not finished."""
        job_id = uuid.uuid4().hex[:16]
        files = self.root / job_id
        job = Job(job_id, kind, "queued", 0.0, None, time.time(), None, None, None, files, map_name)
        with self._lock:
            running = [j for j in self._jobs.values() if j.kind == kind and j.finished is None]
            if kind in self._single and running:
                other = running[0].id
                raise Conflict(
                    f"a {kind} job is already running (job {other}); one runs at a time: "
                    f"wait for it, GET /admin/jobs/{other}",
                    job_id=other,
                )
            self._forget_old()
            self._jobs[job_id] = job
        files.mkdir(parents=True, exist_ok=True)
        thread = threading.Thread(target=self._run, args=(job_id, fn), name=f"job-{kind}")
        thread.daemon = True
        with self._lock:
            self._threads[job_id] = thread
        thread.start()
        return job

    def get(self, job_id: str) -> Job:
        with self._lock:
            if job_id not in self._jobs:
                raise NotFound(
                    f"no job {job_id!r}; job ids are returned by the POST that starts one"
                )
            return self._jobs[job_id]

    def wait(self, job_id: str, timeout: float | None = None) -> Job:
        """Block until the job ends (or the timeout passes) and return its snapshot."""
        with self._lock:
            thread = self._threads.get(job_id)
        if thread is not None:
            thread.join(timeout)
        return self.get(job_id)

    def _update(self, job_id: str, **changes: Any) -> None:
        with self._lock:
            self._jobs[job_id] = replace(self._jobs[job_id], **changes)

    def _run(self, job_id: str, fn: JobFn) -> None:
        self._update(job_id, state="running")

        def progress(fraction: float, stage: str | None = None) -> None:
            changes: dict[str, Any] = {"progress": float(min(1.0, max(0.0, fraction)))}
            if stage is not None:
                changes["stage"] = stage
            self._update(job_id, **changes)

        try:
            result = fn(progress, self.get(job_id).files_dir)
        except VprError as exc:
            self._update(job_id, state="failed", error=str(exc), finished=time.time())
        except Exception as exc:  # a job must never take the server down with it
            detail = "".join(traceback.format_exception_only(type(exc), exc)).strip()
            self._update(job_id, state="failed", error=detail, finished=time.time())
        else:
            self._update(
                job_id, state="succeeded", progress=1.0, result=result, finished=time.time()
            )
        finally:
            with self._lock:
                self._threads.pop(job_id, None)

    def _forget_old(self) -> None:
        """Drop the oldest finished jobs beyond ``max_jobs`` (their files stay on disk)."""
        done = [j for j in self._jobs.values() if j.finished is not None]
        for job in sorted(done, key=lambda j: j.created)[
            : max(0, len(self._jobs) - self._max_jobs)
        ]:
            del self._jobs[job.id]
