"""Where episodes fail: each unsuccessful episode assigned to the stage it ended in.

An `EpisodeResult` says *that* an episode failed (`outcome`), how many solver attempts it made
(`attempts`), whether the last program ran to its end (`executed_ok`) and why it ended
(`error`), but not in which stage as a field of its own. The stage is read from those fields
and, where they do not tell, from the error text, in this order:

``timeout``
    outcome ``timeout``: the supervisor's episode budget ran out before a stage, or a stage's
    request timed out (the error names the stage: ``episode exceeded … before solve``,
    ``solve: … timed out``).
``no result``
    the bench controller got no episode result (``no episode result from the bus``: the
    supervisor did not answer within the episode timeout + 5 s, or was gone).
``observation`` / ``simplification`` / ``retrieval`` / ``code`` (solver) / ``execution`` (sim)
    the supervisor ends an episode whose stage request failed with ``<stage>: <error>``
    (``observe:``/``perceive:``, ``simplify:``, ``retrieve:``, ``solve:``, ``execute:``). A
    ``solve:`` error is the solver refusing its model's answer (``LLMMalformedResponse``: no
    usable code block, after its own re-asks) or failing: no code was written, so it is a
    *code* failure.
``code``
    the last program was refused by the sim's check before it ran: error kinds ``syntax`` and
    ``rejected`` always; ``unknown_object`` and ``api_usage`` when the message has the pre-run
    check's wording: it names the call (``unknown object 'x' in pri.grab; …``), counts the
    arguments (``pri.grab takes 1 argument(s), 3 given``, ``unexpected argument``), or refuses
    a constant without the ``; expected pri.<signature>`` the sim's own errors end with
    (``pri.gripper_ctrl: state must be 'open' or 'close', got 'half'``, ``unknown
    direction``). The same kinds raised while the program ran are *execution* failures; only
    the wording tells them apart (an inference from the text, not a field of the result).
``execution``
    the last program raised while running (``runtime_error``, ``name_error``,
    ``unreachable``, ``timeout``/``cpu_limit``/``memory`` of the policy, a robot API error).
``feedback exhausted``
    a *code* or *execution* failure of the last program after more than one attempt: the
    supervisor only makes another attempt when the previous program failed, so
    ``attempts > 1`` with a failed last program means every attempt the method allows failed.
    (The kind of the last failure is kept as the detail.)
``goal missed``
    outcome ``failure``: the program ran to its end but the final state is not within the
    success threshold of the goal.
``scoring``
    the state could not be scored (``scoring: …``).
``other``
    anything else (``cannot`` or ``executed`` outcomes, which only occur without a goal).

The Summary stage never fails an episode (learning is best effort: a failed summary leaves the
outcome as it was), so it is not among these stages; `learning_gaps` says why successful
episodes taught the library nothing.
"""

from __future__ import annotations

import re
from collections import Counter, defaultdict
from collections.abc import Iterable, Sequence
from typing import Any

from triplebus.bench.metrics import Row

__all__ = [
    "FAILURE_STAGES",
    "NO_RESULT",
    "failure_breakdown",
    "failure_stage",
    "learning_gaps",
]

NO_RESULT = "no episode result from the bus"
"""The error of a row for which the controller got no episode result."""

FAILURE_STAGES: tuple[str, ...] = (
    "timeout",
    "no result",
    "observation",
    "simplification",
    "retrieval",
    "code",
    "execution",
    "feedback exhausted",
    "goal missed",
    "scoring",
    "other",
)
"""Every stage `failure_stage` returns, in pipeline order (roughly)."""

_PREFIX_STAGE = {
    "observe": "observation",
    "perceive": "observation",
    "simplify": "simplification",
    "retrieve": "retrieval",
    "solve": "code",
    "execute": "execution",
}
_KIND = re.compile(r"^([a-z_]+)(?: \(line \d+\))?: ")
_REMOTE_KIND = re.compile(r"answered (\w+):")
_TIMED_OUT_BEFORE = re.compile(r"before (\w+)")
_STATIC_ALWAYS = {"syntax", "rejected"}
# The wording of the sim's pre-run check (services/sim/_executor.py: preflight) for the kinds
# a program can also raise while it runs (module docstring).
_STATIC_COUNTS = re.compile(r"takes \d+ argument\(s\), \d+ given|: unexpected argument ")
_STATIC_VALUES = re.compile(r"unknown direction|state must be 'open' or 'close'")


def _program_failure(kind: str, message: str) -> str:
    """`code` (refused before it ran) or `execution` (raised while running)."""
    if kind in _STATIC_ALWAYS:
        return "code"
    if kind == "unknown_object" and " in pri." in message.partition(";")[0]:
        return "code"
    if kind == "api_usage" and (
        _STATIC_COUNTS.search(message)
        or (_STATIC_VALUES.search(message) and "; expected pri." not in message)
    ):
        return "code"
    return "execution"


def failure_stage(row: Row) -> tuple[str, str] | None:
    """(stage, detail) of an unsuccessful episode, None for a success (module docstring).

    `detail` is the error kind where there is one (``syntax``, ``runtime_error``,
    ``LLMMalformedResponse``, the stage a timeout hit, ...), else "".
    """
    if row.success:
        return None
    err = (row.error or "").strip()
    if err == NO_RESULT:
        return "no result", ""
    if row.outcome == "timeout":
        m = _TIMED_OUT_BEFORE.search(err)
        stage = m.group(1) if m else err.partition(":")[0] if ":" in err else ""
        return "timeout", stage
    if row.outcome == "failure":
        return "goal missed", ""
    if row.outcome != "error":
        return "other", row.outcome
    head, sep, rest = err.partition(": ")
    if sep and head in _PREFIX_STAGE:
        m = _REMOTE_KIND.search(rest)
        return _PREFIX_STAGE[head], m.group(1) if m else ""
    if head == "scoring":
        return "scoring", ""
    m = _KIND.match(err)
    if m is None:  # e.g. "nothing was executed", a TriplebusError's "<Type>: …"
        return "other", head if sep else ""
    kind, message = m.group(1), err[m.end() :]
    stage = _program_failure(kind, message)
    if row.attempts > 1:
        return "feedback exhausted", f"{stage}: {kind}"
    return stage, kind


def _example(r: Row) -> dict[str, Any]:
    return {
        "index": r.index,
        "epoch": r.epoch,
        "run": r.run,
        "instruction": r.instruction,
        "attempts": r.attempts,
        "error": r.error,
        "err": r.err,
        "tasks": r.tasks,
        "code": r.code,
    }


def failure_breakdown(rows: Iterable[Row], examples: int = 2) -> dict[str, dict[str, Any]]:
    """Per method: episodes, failures, and per stage the count, the details' counts and up to
    `examples` examples (instruction, error, the final code). JSON-able."""
    by_method: dict[str, list[Row]] = defaultdict(list)
    for r in rows:
        by_method[r.method].append(r)
    out: dict[str, dict[str, Any]] = {}
    for method, rs in sorted(by_method.items()):
        stages: dict[str, dict[str, Any]] = {}
        for r in rs:
            where = failure_stage(r)
            if where is None:
                continue
            stage, detail = where
            st = stages.setdefault(stage, {"count": 0, "details": Counter(), "examples": []})
            st["count"] += 1
            if detail:
                st["details"][detail] += 1
            if len(st["examples"]) < examples:
                st["examples"].append(_example(r))
        ordered = {s: stages[s] for s in FAILURE_STAGES if s in stages}
        for st in ordered.values():
            st["details"] = dict(st["details"].most_common())
        out[method] = {
            "episodes": len(rs),
            "failed": sum(st["count"] for st in ordered.values()),
            "stages": ordered,
        }
    return out


def learning_gaps(rows: Sequence[Row]) -> dict[str, dict[str, int]]:
    """Per method, why successful episodes added nothing to the library, counted:
    ``summary not run`` (the method or library mode has no Summary stage, or it was not
    seen), ``no proposal`` (the summarizer proposed no complete skill, or failed),
    ``not verified`` (the supervisor's verification refused it), ``not appended`` (verified,
    but the library did not append it), and ``learned``."""
    out: dict[str, dict[str, int]] = {}
    for r in rows:
        if not r.success:
            continue
        c = out.setdefault(r.method, {})
        if r.learned:
            key = "learned"
        elif r.learning is None:
            key = "summary not run"
        elif not r.learning.proposed:
            key = "no proposal"
        elif r.learning.verified is False:
            key = "not verified"
        else:
            key = "not appended"
        c[key] = c.get(key, 0) + 1
    return dict(sorted(out.items()))
