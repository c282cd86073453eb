"""LDIP scoring, in one place for every process (pure Python: no simulator needed).

Published metric: L1 distance of the gripper (flange) position + the sum of the L1 distances
of every scored block + 0.05 when the gripper state differs; success iff the error is below
0.05. The paper's Eq. 4 writes the same test with L2 norms (`norm="l2"`). Mugs are not scored.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from typing import Any, Literal

import msgspec
from triplebus.schemas import Goal, WorldState

__all__ = [
    "STATE_PENALTY",
    "SUCCESS_THRESHOLD",
    "Aggregate",
    "Norm",
    "aggregate",
    "goal_from_state",
    "is_success",
    "parse_goal",
    "state_error",
]

SUCCESS_THRESHOLD = 0.05
STATE_PENALTY = 0.05
Norm = Literal["l1", "l2"]


def _goal_key_name(key: str, names: Mapping[str, str] | None) -> str:
    if names is not None and key in names:
        return names[key]
    base = key.removesuffix("_goal")
    # "red_goal" -> "red_block" (observable set); "block1_goal" -> "block1" (partial set).
    return base if any(ch.isdigit() for ch in base) or base.endswith("_block") else f"{base}_block"


def parse_goal(goal_pos: str | Mapping[str, Any], names: Mapping[str, str] | None = None) -> Goal:
    """Parse an LDIP `goal_pos` (a JSON string, or its decoded dict) into a `Goal`.

    Keys ending in `_goal` become object names (`red_goal` -> `red_block`, `block2_goal` ->
    `block2`); `names` (a scene's goal key -> object name table) overrides that rule.

    Raises:
        ValueError: a required field is missing or malformed.
    """
    raw = json.loads(goal_pos) if isinstance(goal_pos, str) else dict(goal_pos)
    try:
        gripper = tuple(float(v) for v in raw["gripper_pos"])
        state = raw["gripper_state"]
    except KeyError as exc:
        raise ValueError(f"goal_pos lacks {exc.args[0]!r}: {sorted(raw)}") from None
    if len(gripper) != 3 or state not in ("open", "close", "initial"):
        raise ValueError(f"bad gripper_pos/gripper_state in goal_pos: {gripper}, {state!r}")
    objects = {
        _goal_key_name(k, names): (float(v[0]), float(v[1]), float(v[2]))
        for k, v in raw.items()
        if k.endswith("_goal")
    }
    return Goal(gripper_pos=gripper, gripper_state=state, objects=objects)


def goal_from_state(state: WorldState, blocks: Iterable[str] | None = None) -> Goal:
    """A reached state as a `Goal` (re-grounding); `blocks` limits the scored objects."""
    names = list(state.objects) if blocks is None else list(blocks)
    return Goal(
        gripper_pos=state.gripper_pos,
        gripper_state=state.gripper_state,
        objects={n: state.objects[n].position for n in names},
    )


def _dist(a: Iterable[float], b: Iterable[float], norm: Norm) -> float:
    d = [x - y for x, y in zip(a, b, strict=True)]
    return sum(abs(v) for v in d) if norm == "l1" else math.sqrt(sum(v * v for v in d))


def state_error(state: WorldState | Goal, goal: Goal, *, norm: Norm = "l1") -> float:
    """Task error of a reached state (or another goal) against a goal.

    Raises:
        ValueError: the state lacks an object the goal scores (the message names it).
    """
    err = _dist(state.gripper_pos, goal.gripper_pos, norm)
    for name, target in goal.objects.items():
        if name not in state.objects:
            raise ValueError(f"state has no object {name!r} (has {sorted(state.objects)})")
        obj = state.objects[name]
        pos = obj if isinstance(obj, tuple) else obj.position
        err += _dist(pos, target, norm)
    if state.gripper_state != goal.gripper_state:
        err += STATE_PENALTY
    return err


def is_success(error: float, threshold: float = SUCCESS_THRESHOLD) -> bool:
    """LDIP success: error strictly below the threshold."""
    return error < threshold


class Aggregate(msgspec.Struct, frozen=True, kw_only=True):
    """SR = successes / tasks; Err = mean error over tasks; ESR = successes / executed tasks."""

    tasks: int
    executed: int
    successes: int
    sr: float
    err: float
    esr: float


def aggregate(rows: Iterable[tuple[bool, float, bool]]) -> Aggregate:
    """Aggregate (executed_ok, error, success) per task. A task that did not execute counts
    with the error it was given (callers score it against the initial state)."""
    items = list(rows)
    n = len(items)
    executed = sum(1 for ok, _, _ in items if ok)
    succ = sum(1 for _, _, s in items if s)
    return Aggregate(
        tasks=n,
        executed=executed,
        successes=succ,
        sr=succ / n if n else 0.0,
        err=sum(e for _, e, _ in items) / n if n else 0.0,
        esr=succ / executed if executed else 0.0,
    )
