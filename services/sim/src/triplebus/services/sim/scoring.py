"""LDIP scoring: per-task state error, success, and the SR / Err / ESR aggregates.

The published evaluation: error = L1 distance of the gripper (flange) position + the sum of
the L1 distances of every block position + 0.05 if the gripper state differs; success iff
error < 0.05. The paper's Eq. 4 writes the same test with L2 norms (`norm="l2"`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Literal

from triplebus.schemas import Goal, WorldState
from triplebus.services.sim._scene import SceneSpec

__all__ = [
    "STATE_PENALTY",
    "SUCCESS_THRESHOLD",
    "Norm",
    "Summary",
    "TaskScore",
    "aggregate",
    "goal_from_state",
    "is_success",
    "parse_goal",
    "state_error",
]

SUCCESS_THRESHOLD = 0.05
STATE_PENALTY = 0.05
Norm = Literal["l1", "l2"]


def _goal_key_name(key: str, scene: SceneSpec | None) -> str:
    if scene is not None:
        mapping = scene.goal_key_to_name()
        if key in mapping:
            return mapping[key]
    base = key.removesuffix("_goal")
    # "red_goal" -> "red_block" (observable set); "block1_goal" -> "block1" (partial set).
    return base if any(ch.isdigit() for ch in base) or base.endswith("_block") else f"{base}_block"


def parse_goal(goal_pos: str | Mapping[str, Any], scene: SceneSpec | None = None) -> Goal:
    """Parse an LDIP `goal_pos` (a JSON string, or its decoded dict) into a `Goal`.

    Keys ending in `_goal` become object names (`red_goal` -> `red_block`, `block2_goal` ->
    `block2`; with `scene`, its objects' `goal_key`s decide).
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
        _goal_key_name(k, scene): (float(v[0]), float(v[1]), float(v[2]))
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
        ValueError: the state lacks an object the goal scores.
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


@dataclass(frozen=True, slots=True)
class TaskScore:
    """One task's outcome: whether its code executed, and its error (None: no state)."""

    executed: bool
    error: float | None


@dataclass(frozen=True, slots=True)
class Summary:
    """SR = successes / tasks; Err = mean error over tasks with a state; ESR = successes
    among executed tasks / executed tasks."""

    n: int
    n_executed: int
    n_success: int
    sr: float
    err: float
    esr: float

    def as_dict(self) -> dict[str, float | int]:
        return {
            "n": self.n, "n_executed": self.n_executed, "n_success": self.n_success,
            "sr": self.sr, "err": self.err, "esr": self.esr,
        }  # fmt: skip


def aggregate(scores: Iterable[TaskScore], threshold: float = SUCCESS_THRESHOLD) -> Summary:
    """SR / Err / ESR over task scores."""
    items = list(scores)
    n = len(items)
    executed = sum(1 for s in items if s.executed)
    ok = [s.error is not None and is_success(s.error, threshold) for s in items]
    success = sum(ok)
    success_executed = sum(1 for s, good in zip(items, ok, strict=True) if good and s.executed)
    errors = [s.error for s in items if s.error is not None]
    return Summary(
        n=n,
        n_executed=executed,
        n_success=success,
        sr=success / n if n else 0.0,
        err=sum(errors) / len(errors) if errors else 0.0,
        esr=success_executed / executed if executed else 0.0,
    )
