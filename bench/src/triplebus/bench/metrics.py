"""Per-task rows of a benchmark run and their aggregates (SR, Err, ESR).

A row is one episode: which task, under which method/run/epoch, and its error against the
goals our simulator re-grounded (``err``) and, where the file carries them, against the
published goals (``err_published``). Aggregates follow LDIP: SR = successes / tasks,
Err = mean error over all tasks (a task that did not execute is scored from the state it
left, or the initial state), ESR = successes / tasks whose code executed.
"""

from __future__ import annotations

import statistics
from collections import defaultdict
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import msgspec
from triplebus.policy.scoring import SUCCESS_THRESHOLD, Aggregate, aggregate

__all__ = [
    "Learning",
    "Row",
    "Stat",
    "Usage",
    "by_group",
    "mean_std",
    "summarize",
    "summary_table",
]


class Usage(msgspec.Struct, kw_only=True):
    """Model calls of one stage of one episode: how many, their wall time and tokens in/out
    (a copy of the episode result's `LLMUsage`, so `results.jsonl` keeps its own format)."""

    calls: int = 0
    latency_s: float = 0.0
    prompt_tokens: int = 0
    completion_tokens: int = 0


class Learning(msgspec.Struct, kw_only=True):
    """What the Summary stage of one episode did, as the controller saw it on the bus.

    `proposed` is the API the summarizer proposed ("" = no complete proposal; `reason` is
    then its reason, or the summarizer's error). `verified` is the supervisor's verdict
    (`SkillVerdict.accepted`; None when no verdict was published, i.e. nothing complete was
    proposed), with its `checks` and `reasons`. Whether the library then appended it is the
    row's `learned`.
    """

    proposed: str = ""
    reason: str = ""
    verified: bool | None = None
    checks: dict[str, bool] = {}
    reasons: list[str] = []


class Row(msgspec.Struct, kw_only=True):
    """One episode of a benchmark run (one line of `results.jsonl`)."""

    method: str
    run: int
    epoch: int
    index: int
    instruction: str
    family: str
    level: int
    implicit: int = 0
    api_calls: int = 0
    outcome: str
    executed: bool
    err: float | None
    success: bool
    err_published: float | None = None
    success_published: bool | None = None
    attempts: int = 0
    wall_s: float = 0.0
    llm_s: float = 0.0
    tasks: list[str] = []
    code: str = ""
    error: str = ""
    learned: list[str] = []
    library_version: int = 0
    # Seconds per stage as the supervisor timed them (`EpisodeResult.stage_latency_s`:
    # observe, simplify, retrieve, solve, execute, sim_policy, summarize, verify, learn, total).
    stage_s: dict[str, float] = {}
    # Model calls per stage (`EpisodeResult.llm_usage`): simplify, solve, summarize, verify.
    llm: dict[str, Usage] = {}
    models: dict[str, str] = {}  # role -> backend:model that answered
    unresolved: list[str] = []  # what the simplifier could not map to the scene
    learning: Learning | None = None  # None: the Summary stage did not run (or was not seen)
    session: str = ""  # the bench session that ran it (`sessions.jsonl`); "" before recorded

    def key(self) -> tuple[str, int, int, int]:
        """What identifies the episode for resuming: (method, run, epoch, task index)."""
        return (self.method, self.run, self.epoch, self.index)


def _agg(rows: Iterable[Row], published: bool = False) -> Aggregate:
    if published:
        use = [r for r in rows if r.err_published is not None]
        return aggregate(
            (r.executed, r.err_published or 0.0, bool(r.success_published)) for r in use
        )
    use = [r for r in rows if r.err is not None]
    return aggregate((r.executed, r.err or 0.0, r.success) for r in use)


class Stat(msgspec.Struct, kw_only=True):
    """An aggregate over one or more runs: mean and (population) std of SR, Err, ESR."""

    tasks: int
    runs: int
    sr: float
    sr_std: float
    err: float
    err_std: float
    esr: float
    esr_std: float


def mean_std(aggs: Sequence[Aggregate]) -> Stat:
    """Mean ± std over the runs' aggregates (std 0 for one run)."""

    def ms(xs: list[float]) -> tuple[float, float]:
        if not xs:
            return 0.0, 0.0
        return statistics.fmean(xs), statistics.pstdev(xs) if len(xs) > 1 else 0.0

    sr, sr_s = ms([a.sr for a in aggs])
    err, err_s = ms([a.err for a in aggs])
    esr, esr_s = ms([a.esr for a in aggs])
    tasks = round(statistics.fmean([a.tasks for a in aggs])) if aggs else 0
    return Stat(
        tasks=tasks,
        runs=len(aggs),
        sr=sr,
        sr_std=sr_s,
        err=err,
        err_std=err_s,
        esr=esr,
        esr_std=esr_s,
    )


def summarize(rows: Iterable[Row], *, published: bool = False) -> Stat:
    """SR/Err/ESR of `rows`, per run and then mean ± std over the runs."""
    per_run: dict[int, list[Row]] = defaultdict(list)
    for r in rows:
        per_run[r.run].append(r)
    aggs = [_agg(rs, published) for _, rs in sorted(per_run.items())]
    return mean_std([a for a in aggs if a.tasks])


def by_group(
    rows: Iterable[Row], key: Callable[[Row], Any], *, published: bool = False
) -> dict[Any, Stat]:
    """`summarize` per value of `key(row)` (family, level, method, epoch...), sorted by key."""
    groups: dict[Any, list[Row]] = defaultdict(list)
    for r in rows:
        groups[key(r)].append(r)
    return {k: summarize(v, published=published) for k, v in sorted(groups.items())}


def summary_table(rows: Sequence[Row], *, threshold: float = SUCCESS_THRESHOLD) -> dict[str, Any]:
    """Every figure of a run as one JSON-able dict: per method (and epoch) overall, per
    family, per complexity level, against re-grounded and published goals."""
    out: dict[str, Any] = {"threshold": threshold, "methods": {}}
    for method, mrows in sorted(_split(rows, lambda r: r.method).items()):
        epochs = _split(mrows, lambda r: r.epoch)
        last = max(epochs)
        final = epochs[last]
        entry: dict[str, Any] = {
            "overall": msgspec.to_builtins(summarize(final)),
            "overall_published": msgspec.to_builtins(summarize(final, published=True)),
            "by_family": {
                k: msgspec.to_builtins(v) for k, v in by_group(final, lambda r: r.family).items()
            },
            "by_level": {
                str(k): msgspec.to_builtins(v)
                for k, v in by_group(final, lambda r: r.level).items()
            },
            "by_level_published": {
                str(k): msgspec.to_builtins(v)
                for k, v in by_group(final, lambda r: r.level, published=True).items()
            },
            "by_family_published": {
                k: msgspec.to_builtins(v)
                for k, v in by_group(final, lambda r: r.family, published=True).items()
            },
        }
        if len(epochs) > 1:
            entry["by_epoch"] = {
                str(e): msgspec.to_builtins(summarize(rs)) for e, rs in sorted(epochs.items())
            }
        out["methods"][method] = entry
    return out


def _split(rows: Iterable[Row], key: Callable[[Row], Any]) -> dict[Any, list[Row]]:
    out: dict[Any, list[Row]] = defaultdict(list)
    for r in rows:
        out[key(r)].append(r)
    return dict(out)
