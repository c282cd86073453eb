"""LDIP scoring of a final state against a goal (pure Python, so any process can score).

Published metric: L1 distance of the gripper position + the sum of L1 distances of each
scored block + 0.05 when the gripper state differs; success iff the error is below 0.05.
The paper's Eq. 4 writes the same test with L2 norms (`metric="l2"`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Literal

import msgspec

from triplebus.schemas import Goal, WorldState

__all__ = ["GRIPPER_STATE_PENALTY", "SUCCESS_THRESHOLD", "Aggregate", "aggregate", "score", "to_goal"]

SUCCESS_THRESHOLD = 0.05
GRIPPER_STATE_PENALTY = 0.05

Metric = Literal["l1", "l2"]


def _dist(a: Iterable[float], b: Iterable[float], metric: Metric) -> float:
    d = [x - y for x, y in zip(a, b, strict=True)]
    return sum(abs(v) for v in d) if metric == "l1" else math.sqrt(sum(v * v for v in d))


def score(state: WorldState, goal: Goal, metric: Metric = "l1") -> float:
    """Error of `state` against `goal`.

    Raises:
        KeyError: the goal scores an object the state does not have (names the object).
    """
    err = _dist(state.gripper_pos, goal.gripper_pos, metric)
    if state.gripper_state != goal.gripper_state:
        err += GRIPPER_STATE_PENALTY
    for name, pos in goal.objects.items():
        try:
            have = state.objects[name].position
        except KeyError:
            raise KeyError(f"goal scores {name!r} but the final state has {sorted(state.objects)}") from None
        err += _dist(have, pos, metric)
    return err


def to_goal(state: WorldState, scored: Iterable[str]) -> Goal:
    """The goal a final state stands for, scoring only the named objects (blocks, not mugs)."""
    return Goal(
        gripper_pos=state.gripper_pos,
        gripper_state=state.gripper_state,
        objects={n: state.objects[n].position for n in scored if n in state.objects},
    )


class Aggregate(msgspec.Struct, frozen=True, kw_only=True):
    """SR = successes / tasks; Err = mean error; ESR = successes / tasks that executed."""

    tasks: int
    executed: int
    successes: int
    sr: float
    err: float
    esr: float


def aggregate(rows: Iterable[tuple[bool, float, bool]]) -> Aggregate:
    """Aggregate (executed_ok, error, success) per task. A task that did not execute counts
    with the error it was given (callers score it against the initial state)."""
    rows = list(rows)
    n = len(rows)
    executed = sum(1 for ok, _, _ in rows if ok)
    succ = sum(1 for _, _, s in rows if s)
    return Aggregate(
        tasks=n,
        executed=executed,
        successes=succ,
        sr=succ / n if n else 0.0,
        err=sum(e for _, e, _ in rows) / n if n else 0.0,
        esr=succ / executed if executed else 0.0,
    )
