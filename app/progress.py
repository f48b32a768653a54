"""Progress of long work, stage by stage: a tqdm bar on a terminal, log lines in a server.

A ``Stage`` is a progress callback ``stage(done, total)`` for one named stage of some work
(render, extract, index). On the command line it draws a tqdm bar (counts, rate, time left);
in a server it logs a line at the first report, then every ``every_fraction`` of the work or
every ``every_s`` seconds, whichever comes first, with the counts, the rate and an estimate of
the time left, and a last line when the stage is done. ``Reporter`` makes the stages of one
piece of work alike, and may also hand every report to a ``watch`` callback (a server's
``/ready`` shows the stage at work). ``Plan`` turns the stages of one job into one fraction
of the whole job.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

ProgressFn = Callable[[int, int], None]
# watch(stage, fraction of that stage done or None, the stage's line as it would be logged)
WatchFn = Callable[[str, float | None, str], None]

EVERY_FRACTION = 0.1
EVERY_S = 5.0
MIN_RATE_S = 1.0  # no rate is told over less time than this
MIN_TIMED = 3  # ... nor over fewer items than this: one slow first item is no rate


def duration(seconds: float) -> str:
    """A person's reading of a duration: '8 s', '2 min 05 s', '1 h 03 min'."""
    s = max(0, round(seconds))
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"


class Stage:
    """Reports one stage's ``done`` of ``total`` (called as a ``ProgressFn``).

    The clock starts at ``start()`` or else at the first report, so a stage may be made
    before its work starts; the rate and the time left are measured from the first report on
    (what comes before it, such as starting worker processes, is not a rate), and told only
    once ``MIN_TIMED`` items and ``MIN_RATE_S`` seconds have passed since that report: before
    that, the first item's time (or a burst of items at once) is no estimate of the rest.
    ``watch``, when given, receives every report (``WatchFn``).
    """

    def __init__(
        self,
        name: str,
        unit: str = "item",
        bar: bool = False,
        log: logging.Logger | None = None,
        label: str = "",
        every_fraction: float = EVERY_FRACTION,
        every_s: float = EVERY_S,
        clock: Callable[[], float] = time.monotonic,
        watch: WatchFn | None = None,
    ) -> None:
        self.name, self.unit, self.label = name, unit, label
        self.watch = watch
        self.clock = clock
        self.bar, self.log = bar, log
        self.every_fraction, self.every_s = every_fraction, every_s
        self._t0: float | None = None
        self._t_first: float | None = None
        self._done0 = 0
        self._last_t = 0.0
        self._last_done = 0
        self._tq: Any = None
        self.finished = False

    def start(self) -> Stage:
        """Start the clock now (the work begins); returns the stage."""
        if self._t0 is None:
            self._t0 = self.clock()
        return self

    def __call__(self, done: int, total: int) -> None:
        if self.finished:
            return
        now = self.clock()
        first = self._t_first is None
        if first:
            self._t_first, self._done0, self._last_t = now, done, now
            if self._t0 is None:
                self._t0 = now
        if self.bar:
            self._draw(done, total)
        if self.watch is not None:
            self.watch(
                self.name, min(1.0, done / total) if total else None, self.line(done, total, now)
            )
        if self.log is not None:
            step = max(1, int(self.every_fraction * total))
            end = done >= total
            due = done - self._last_done >= step or now - self._last_t >= self.every_s
            if first or end or due:
                self.log.info("%s", self.line(done, total, now))
                self._last_t, self._last_done = now, done
        if done >= total:
            self.finished = True
            if self._tq is not None:
                self._tq.close()

    def _draw(self, done: int, total: int) -> None:
        if self._tq is None:
            from tqdm import tqdm

            self._tq = tqdm(total=total, desc=self.name, unit=self.unit)
        self._tq.update(done - self._tq.n)

    def line(self, done: int, total: int, now: float | None = None) -> str:
        """'extract: 96/478 photos (20 %), 3.9 photos/s, about 1 min 38 s left'."""
        now = self.clock() if now is None else now
        head = f"{self.label}{self.name}:"
        if done >= total:
            elapsed = now - (self._t0 if self._t0 is not None else now)
            return f"{head} {total} {self.unit}s done in {duration(elapsed)}"
        pct = 100 * done // max(total, 1)
        text = f"{head} {done}/{total} {self.unit}s ({pct} %)"
        since = now - (self._t_first if self._t_first is not None else now)
        timed = done - self._done0
        if timed >= MIN_TIMED and since >= MIN_RATE_S:  # results may come in bursts
            rate = timed / since
            left = (total - done) / rate
            text += f", {rate:.1f} {self.unit}s/s, about {duration(left)} left"
        return text


@dataclass(frozen=True)
class Reporter:
    """Makes the ``Stage`` of each step of one piece of work: bars, log lines, or nothing."""

    bar: bool = False
    log: logging.Logger | None = None
    label: str = ""
    watch: WatchFn | None = None

    def stage(self, name: str, unit: str) -> Stage | None:
        """A stage reporting as this reporter does; None when it reports nowhere."""
        if not self.bar and self.log is None and self.watch is None:
            return None
        return Stage(name, unit, self.bar, self.log, self.label, watch=self.watch)

    def note(self, text: str, stage: str | None = None) -> None:
        """One line about a step without counts (on stderr with bars, else in the log); with
        ``stage``, that stage is the one at work now (told to ``watch``)."""
        if self.watch is not None and stage is not None:
            self.watch(stage, None, text)
        if self.log is not None:
            self.log.info("%s%s", self.label, text)
        elif self.bar:
            import sys

            print(f"{self.label}{text}", file=sys.stderr, flush=True)


def both(*fns: ProgressFn | None) -> ProgressFn | None:
    """One progress callback calling each of ``fns`` that is not None (None if none is)."""
    live = [f for f in fns if f is not None]
    if not live:
        return None

    def call(done: int, total: int) -> None:
        for f in live:
            f(done, total)

    return call


class Plan:
    """The stages of one job as one fraction of the whole job: ``report(fraction, stage)``.

    ``shares`` names the stages in the order they run with the share of the job each takes
    (normalised to sum to 1). ``plan.stage(name)`` is the ``ProgressFn`` of that stage: its
    ``done / total`` fills the stage's share after those of the stages before it. The fraction
    never goes back, and reaches 1 only at ``plan.done()``.
    """

    def __init__(self, shares: dict[str, float], report: Callable[[float, str], None]) -> None:
        if not shares or min(shares.values()) <= 0:
            raise ValueError(f"shares must be positive, one per stage; got {shares!r}")
        whole = sum(shares.values())
        self.report = report
        self._start: dict[str, float] = {}
        self._share: dict[str, float] = {}
        at = 0.0
        for name, share in shares.items():
            self._start[name], self._share[name] = at, share / whole
            at += share / whole
        self._fraction = 0.0

    def stage(self, name: str) -> ProgressFn:
        """The progress callback of stage ``name`` (it reports from its first call on)."""
        if name not in self._start:
            raise ValueError(f"unknown stage {name!r}; the stages are {list(self._start)}")
        start, share = self._start[name], self._share[name]

        def call(done: int, total: int) -> None:
            part = min(1.0, done / total) if total > 0 else 1.0
            self._tell(start + share * part, name)

        return call

    def done(self) -> None:
        """The whole job is done: 1.0."""
        self._tell(1.0, "done")

    def _tell(self, fraction: float, name: str) -> None:
        # the last stage's end is 1 - rounding: only done() says the job is over
        fraction = min(fraction, 1.0 if name == "done" else 0.999)
        self._fraction = max(self._fraction, fraction)
        self.report(self._fraction, name)
