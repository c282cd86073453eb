"""Progress of a benchmark run: episodes done per method and overall, running SR, ETA.

On a terminal it is a rich display, one bar for the whole run and one per method; written to
anything else (a log file of a long run, a pipe) it is one plain line per finished episode::

    12:03:04 triple-s r0 e0 #17 success 41.2 s | triple-s 12/35 SR 41.7% | all 12/245 | ETA 2:41:10

The ETA is the episodes left times this session's mean time per finished episode (the time
since the session started, deployment start-ups included, over the episodes it finished), so
a resumed run estimates from its own pace, not from the episodes an earlier session did.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from datetime import datetime
from typing import Any

from triplebus.bench.metrics import Row

__all__ = ["Progress", "format_eta"]


def format_eta(seconds: float | None) -> str:
    """`H:MM:SS`, or `?` before anything finished."""
    if seconds is None:
        return "?"
    s = max(0, round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


class Progress:
    """Counts and shows finished episodes (module docstring).

    Args:
        console: a rich console (its `is_terminal` picks bars or lines).
        totals: episodes planned per method (all runs and epochs).
        done: per method, the rows already in `results.jsonl` (a resumed run).
        enabled: False shows nothing (tests, `--no-progress`).
        clock: seconds (monotonic), replaceable in tests.
    """

    def __init__(
        self,
        console: Any,
        totals: dict[str, int],
        done: list[Row],
        enabled: bool = True,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.console, self.totals, self.clock = console, dict(totals), clock
        self.done = {m: 0 for m in totals}
        self.succ = {m: 0 for m in totals}
        for r in done:
            if r.method in self.done:
                self.done[r.method] += 1
                self.succ[r.method] += int(r.success)
        self.session = 0  # finished in this session
        self.t0 = clock()
        self.enabled = enabled
        self._bar: Any = None
        self._jobs: dict[str, Any] = {}
        if enabled and getattr(console, "is_terminal", False):
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

            self._bar = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[info]}"),
                console=console,
            )
            self._jobs["*"] = self._bar.add_task(
                "all", total=self.total, completed=self.all_done, info=""
            )
            for m in totals:
                self._jobs[m] = self._bar.add_task(
                    m, total=totals[m], completed=self.done[m], info=self._sr(m)
                )

    @property
    def total(self) -> int:
        return sum(self.totals.values())

    @property
    def all_done(self) -> int:
        return sum(self.done.values())

    def eta_s(self) -> float | None:
        """Seconds left at this session's pace; None before an episode finished."""
        if not self.session:
            return None
        return (self.total - self.all_done) * (self.clock() - self.t0) / self.session

    def _sr(self, method: str) -> str:
        n = self.done[method]
        return f"SR {self.succ[method] / n:.1%}" if n else ""

    def __enter__(self) -> Progress:
        if self._bar is not None:
            self._bar.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._bar is not None:
            self._bar.stop()

    def stage(self, method: str, text: str) -> None:
        """What a method's deployment is doing (starting, running epoch e, stopping)."""
        if self._bar is not None:
            self._bar.update(self._jobs[method], description=f"{method}: {text}")
        elif self.enabled:
            self.console.print(f"{datetime.now():%H:%M:%S} {method}: {text}", highlight=False)

    def add(self, row: Row) -> None:
        """One finished episode (already written to `results.jsonl`)."""
        m = row.method
        self.done[m] = self.done.get(m, 0) + 1
        self.succ[m] = self.succ.get(m, 0) + int(row.success)
        self.totals.setdefault(m, self.done[m])
        self.session += 1
        if self._bar is not None:
            eta = f"ETA {format_eta(self.eta_s())}"
            self._bar.update(self._jobs[m], advance=1, info=self._sr(m))
            self._bar.update(self._jobs["*"], advance=1, info=eta)
        elif self.enabled:
            self.console.print(self.line(row), highlight=False, soft_wrap=True)

    def line(self, row: Row) -> str:
        """The plain line for one finished episode."""
        m = row.method
        return (
            f"{datetime.now():%H:%M:%S} {m} r{row.run} e{row.epoch} #{row.index} "
            f"{row.outcome} {row.wall_s:.1f} s | {m} {self.done[m]}/{self.totals[m]} "
            f"{self._sr(m)} | all {self.all_done}/{self.total} | ETA {format_eta(self.eta_s())}"
        )
