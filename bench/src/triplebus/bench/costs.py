"""What episodes cost, per method: wall time, each stage's latency, and each role's model
calls, tokens and tokens per second.

Sources, per episode (one `Row`):

- ``wall_s``: submit to result, as the bench controller measured it (what a user waits);
- ``stage_s``: the supervisor's seconds per stage (`EpisodeResult.stage_latency_s`), which
  include the bus, queueing behind other episodes and the role's own work; ``execute``
  holds ``sim_policy`` (the policy program itself);
- ``llm``: the model calls of each stage (`EpisodeResult.llm_usage`): their number, their wall
  time as the role's LLM client measured it around each call, and the tokens in (prompt) and
  out (completion) the backend reported (0 when it reports none, as the rules backend does).

Per role, ``out_per_s`` is completion tokens / model seconds and ``in_per_s`` prompt tokens /
model seconds, both over all of the role's calls: one call spends its time on both (the engine
evaluates the prompt, then generates), so neither is the engine's raw generation or prompt
speed — they are what the role got per second of waiting for its model.
"""

from __future__ import annotations

import math
import statistics
from collections import defaultdict
from collections.abc import Iterable, Sequence
from typing import Any

from triplebus.bench.metrics import Row, Usage

__all__ = ["ROLE_OF_STAGE", "STAGES", "llm_usage_of", "percentile", "stage_costs"]

STAGES: tuple[str, ...] = (
    "observe",
    "perceive",
    "simplify",
    "retrieve",
    "solve",
    "execute",
    "sim_policy",
    "summarize",
    "verify",
    "learn",
)
"""The supervisor's stage names, in episode order (`total` is the whole episode)."""

ROLE_OF_STAGE: dict[str, str] = {
    "simplify": "simplifier",
    "solve": "solver",
    "summarize": "summarizer",
    "verify": "summarizer",  # the critic prompt, when the supervisor asks for it
}
"""Which LLM role answers a stage's model calls."""


def percentile(xs: Sequence[float], q: float) -> float:
    """The `q`-th percentile (0..100) by linear interpolation between order statistics
    (numpy's default); 0.0 for no values."""
    if not xs:
        return 0.0
    s = sorted(xs)
    pos = (len(s) - 1) * q / 100.0
    lo, hi = math.floor(pos), math.ceil(pos)
    return s[lo] + (s[hi] - s[lo]) * (pos - lo)


def _dist(xs: Sequence[float]) -> dict[str, float]:
    return {
        "n": len(xs),
        "median": statistics.median(xs) if xs else 0.0,
        "p90": percentile(xs, 90.0),
        "mean": statistics.fmean(xs) if xs else 0.0,
    }


def _method_costs(rows: Sequence[Row]) -> dict[str, Any]:
    stages: dict[str, list[float]] = defaultdict(list)
    for r in rows:
        for stage, s in r.stage_s.items():
            if stage != "total":
                stages[stage].append(s)
    roles: dict[str, dict[str, Any]] = {}
    per_episode: dict[str, list[float]] = defaultdict(list)
    for r in rows:
        seen: dict[str, float] = defaultdict(float)
        for stage, u in r.llm.items():
            role = ROLE_OF_STAGE.get(stage, stage)
            acc = roles.setdefault(
                role,
                {"calls": 0, "model_s": 0.0, "prompt_tokens": 0, "completion_tokens": 0,
                 "episodes": 0},
            )  # fmt: skip
            acc["calls"] += u.calls
            acc["model_s"] += u.latency_s
            acc["prompt_tokens"] += u.prompt_tokens
            acc["completion_tokens"] += u.completion_tokens
            seen[role] += u.latency_s
        for role, s in seen.items():
            roles[role]["episodes"] += 1
            per_episode[role].append(s)
    for role, acc in roles.items():
        calls, secs = acc["calls"], acc["model_s"]
        acc["calls_per_episode"] = calls / acc["episodes"] if acc["episodes"] else 0.0
        acc["prompt_tokens_per_call"] = acc["prompt_tokens"] / calls if calls else 0.0
        acc["completion_tokens_per_call"] = acc["completion_tokens"] / calls if calls else 0.0
        acc["s_per_call"] = secs / calls if calls else 0.0
        acc["out_per_s"] = acc["completion_tokens"] / secs if secs > 0 else 0.0
        acc["in_per_s"] = acc["prompt_tokens"] / secs if secs > 0 else 0.0
        acc["model_s_per_episode"] = _dist(per_episode[role])
    ordered = {s: _dist(stages[s]) for s in STAGES if s in stages}
    ordered.update({s: _dist(v) for s, v in sorted(stages.items()) if s not in ordered})
    return {
        "episodes": len(rows),
        "wall_s": _dist([r.wall_s for r in rows]),
        "episode_s": _dist([r.stage_s["total"] for r in rows if "total" in r.stage_s]),
        "llm_s": _dist([r.llm_s for r in rows]),
        "stages": ordered,
        "roles": dict(sorted(roles.items())),
    }


def stage_costs(rows: Iterable[Row]) -> dict[str, dict[str, Any]]:
    """Per method: episodes, wall time, supervisor-timed episode time, model time, each stage's
    latency (n, median, p90, mean over the episodes that ran it) and each role's calls,
    tokens and tokens/s (module docstring). JSON-able."""
    by_method: dict[str, list[Row]] = defaultdict(list)
    for r in rows:
        by_method[r.method].append(r)
    return {m: _method_costs(rs) for m, rs in sorted(by_method.items())}


def llm_usage_of(res: Any) -> dict[str, Usage]:
    """The model calls per stage of an `EpisodeResult` (its `llm_usage`: stage -> `LLMUsage`),
    as the bench's own `Usage`; {} for a result that has none (an older supervisor)."""
    raw = getattr(res, "llm_usage", None) or {}
    return {
        str(stage): Usage(
            calls=int(getattr(u, "calls", 0)),
            latency_s=float(getattr(u, "latency_s", 0.0)),
            prompt_tokens=int(getattr(u, "prompt_tokens", 0)),
            completion_tokens=int(getattr(u, "completion_tokens", 0)),
        )
        for stage, u in raw.items()
    }
