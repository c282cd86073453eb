"""What a simplifier's minimal tasks would do to the scene, checked against the task's goal.

The simplifier hands the solver a plan in the task forms its templates teach ("Pick up A.",
"Place A 0.10 m left of B.", "Stack A on B.", "Put A into MUG.", "Place A in the middle of B
and C.", "Move the gripper 0.05 m up of A.", ...; also the rules planner's lower-case "put A
in B" and "move the gripper D m above A"). `follow_plan` reads those forms and follows
their effect on the scene step by step, from the scene the simplifier saw: where each object
ends up (horizontally: a placement drops the object onto whatever is below) and where the
gripper ends up. `score_plan` compares that with the goal the benchmark scores against:

- **objects**: the plan moves exactly the objects the goal moved (more than 5 cm);
- **placements**: and each moved object it puts down lands within 5 cm (horizontally) of
  where the goal has it, and each it only picks up (never puts down) is one the goal has
  lifted (more than 5 cm above where it started, as a pick-up that ends at home leaves it);
- **gripper** (only where the goal moves no object): the plan leaves the flange within 5 cm
  of the goal's flange position;
- **right** = all of these that apply, and every task in a known form.

So a change of the simplifier's prompt or model can be measured on the simplify stage alone,
in seconds per task instead of minutes per episode, and a failed episode whose plan is right
is the solver's or the executor's failure, not the simplifier's.

"The lightest (heaviest) of A, B and C" leaves the choice to measured masses: it counts as
the one candidate the goal moved, but only when the instruction speaks of weight at all;
otherwise the plan has put a mass test where the request asked for something else.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from triplebus.policy.api import DIRECTIONS, OBJ_POSE_Z_OFFSET
from triplebus.policy.scoring import Goal
from triplebus.schemas import SceneObservation

__all__ = [
    "MOVED_M",
    "PLACED_M",
    "FollowedPlan",
    "PlanScore",
    "follow_plan",
    "goal_moved",
    "score_plan",
]

MOVED_M = 0.05
"""An object the goal has more than this far from where it started was moved (a stack placed
beside an object can push it a few centimetres: that is not a move the plan has to make)."""
PLACED_M = 0.05
"""A put-down object lands right within this horizontal distance of its goal; a flange within
this distance (3-D) of the goal's flange is right."""

_NAME = r"[A-Za-z0-9_]+"
_SLOT = rf"(?:the (?:lightest|heaviest) of {_NAME}(?:, {_NAME})* and {_NAME}|{_NAME})"
_D = r"(?P<d>[0-9]+(?:\.[0-9]+)?)"
_DIR = r"(?P<dir>forward|backward|left|right|up|down)"
_SAME_AS = {"above": "up", "over": "up", "below": "down"}  # the rules planner's words
_CHOICE = re.compile(
    rf"the (lightest|heaviest) of (?P<names>{_NAME}(?:, {_NAME})* and {_NAME})", re.IGNORECASE
)
_WEIGHT_WORDS = re.compile(r"\b(light|heav|weigh|mass|kg\b|gram)", re.IGNORECASE)

# (kind, pattern) in the order they are tried: the longer "Place" forms before the shorter.
_FORMS: list[tuple[str, re.Pattern[str]]] = [
    (kind, re.compile(f"^{pattern}$", re.IGNORECASE))  # the rules planner writes lower case
    for kind, pattern in [
        ("none", r"(?:Open the gripper|Close the gripper|Measure the mass of \S+|Say: .*)"),
        ("reset", r"Reset the robot to its home pose"),
        ("grip_at", rf"Move the gripper (?:to )?{_D} m {_DIR} of (?P<ref>{_SLOT})"),
        ("grip_at", rf"Move the gripper (?:to )?{_D} m (?P<dir>above|over|below) (?P<ref>{_SLOT})"),
        ("grip_by", rf"Move the gripper {_D} m {_DIR}"),
        ("pick", rf"Pick up (?P<obj>{_SLOT})"),
        ("middle", rf"Place (?P<obj>{_SLOT}) in the middle of (?P<a>{_SLOT}) and (?P<b>{_SLOT})"),
        ("offset", rf"Place (?P<obj>{_SLOT}) {_D} m {_DIR} of (?P<ref>{_SLOT})"),
        ("on", rf"(?:Place|Stack|Put) (?P<obj>{_SLOT}) (?:on|onto|into|in) (?P<ref>{_SLOT})"),
    ]
]


@dataclass
class FollowedPlan:
    """Where a plan leaves the scene: final positions (world, metres), the flange (robot
    frame), what it moved, what it only picked up, and what could not be followed."""

    positions: dict[str, np.ndarray]
    flange: np.ndarray
    moved: set[str] = field(default_factory=set)
    held: set[str] = field(default_factory=set)
    unreadable: list[str] = field(default_factory=list)  # tasks in no known form
    unknown: list[str] = field(default_factory=list)  # names the scene does not have


@dataclass(frozen=True)
class PlanScore:
    """`score_plan`'s verdict. `gripper` is None where the goal moved an object (the flange's
    last pose is then the solver's convention, not the plan's)."""

    objects: bool
    placements: bool
    gripper: bool | None
    forms: bool
    moved_by_goal: tuple[str, ...]
    moved_by_plan: tuple[str, ...]

    @property
    def right(self) -> bool:
        return self.objects and self.placements and self.gripper is not False and self.forms


def _resolve(slot: str, scene_names: set[str], goal_moved: set[str], by_weight: bool) -> str:
    """The object a slot names; "" if none. A mass choice is the goal's moved candidate."""
    choice = _CHOICE.fullmatch(slot)
    if choice is None:
        return slot if slot in scene_names else ""
    if not by_weight:
        return ""
    names = re.split(r", | and ", choice.group("names"))
    chosen = [n for n in names if n in goal_moved and n in scene_names]
    return chosen[0] if len(chosen) == 1 else ""


def follow_plan(
    tasks: Sequence[str],
    scene: SceneObservation,
    *,
    instruction: str = "",
    goal_moved: set[str] | frozenset[str] = frozenset(),
    references: Mapping[str, tuple[float, float, float]] | None = None,
) -> FollowedPlan:
    """Follow `tasks` (the simplifier's minimal tasks) from `scene`.

    `instruction` and `goal_moved` only decide a mass choice (see the module doc).
    `references`: where an object a placement is made relative to stands (default: where the
    plan has it so far). `score_plan` passes the goal's final positions, so that a placement
    is judged against its reference as the goal left it: a stack of three slides and pushes
    the block below by centimetres, and the goal has every block of it there.
    """
    pos = {o.name: np.array(o.position, dtype=float) for o in scene.objects}
    refs = {n: np.array(p, dtype=float) for n, p in (references or {}).items()}

    def at(name: str) -> np.ndarray:
        return refs.get(name, pos[name])

    home = np.array(scene.gripper_pos, dtype=float)
    out = FollowedPlan(positions=pos, flange=home.copy())
    names = set(pos)
    by_weight = bool(_WEIGHT_WORDS.search(instruction))

    def obj(slot: str) -> str:
        name = _resolve(slot, names, set(goal_moved), by_weight)
        if not name:
            out.unknown.append(slot)
        return name

    def flange_at(name: str) -> np.ndarray:  # the flange pose `get_obj_pose` gives for it
        return pos[name] - np.array([0.0, 0.0, OBJ_POSE_Z_OFFSET])

    def put(name: str, xy: np.ndarray) -> None:
        if name:
            pos[name] = np.array([xy[0], xy[1], pos[name][2]])
            out.moved.add(name)
            out.held.discard(name)
            out.flange = flange_at(name)

    for raw in tasks:
        task = raw.strip().rstrip(".")
        kind, m = next(((k, p.fullmatch(task)) for k, p in _FORMS if p.fullmatch(task)), ("", None))
        if m is None:
            out.unreadable.append(raw)
            continue
        groups = m.groupdict()
        word = (groups.get("dir") or "").lower()
        word = _SAME_AS.get(word, word)
        step = float(groups["d"]) * np.array(DIRECTIONS[word]) if word else None
        if kind == "reset":
            out.flange = home.copy()
        elif kind == "grip_by" and step is not None:
            out.flange = out.flange + step
        elif kind == "grip_at" and step is not None:
            ref = obj(groups["ref"])
            if ref:
                out.flange = flange_at(ref) + step
        elif kind == "pick":
            name = obj(groups["obj"])
            if name:
                out.flange = flange_at(name)
                out.moved.add(name)
                out.held.add(name)
        elif kind == "middle":
            name, a, b = obj(groups["obj"]), obj(groups["a"]), obj(groups["b"])
            if name and a and b:
                put(name, (at(a) + at(b)) / 2)
        elif kind == "offset" and step is not None:
            name, ref = obj(groups["obj"]), obj(groups["ref"])
            if name and ref:
                put(name, at(ref) + step)
        elif kind == "on":
            name, ref = obj(groups["obj"]), obj(groups["ref"])
            if name and ref:
                put(name, at(ref))
    return out


def goal_moved(scene: SceneObservation, goal: Goal) -> set[str]:
    """The objects `goal` has more than `MOVED_M` from where `scene` has them."""
    start: Mapping[str, tuple[float, float, float]] = {o.name: o.position for o in scene.objects}
    return {
        name
        for name, where in goal.objects.items()
        if name in start and float(np.linalg.norm(np.subtract(where, start[name]))) > MOVED_M
    }


def score_plan(
    tasks: Sequence[str], scene: SceneObservation, goal: Goal, *, instruction: str = ""
) -> PlanScore:
    """How `tasks`, followed from `scene`, compare with `goal` (see the module doc)."""
    moved = goal_moved(scene, goal)
    plan = follow_plan(
        tasks, scene, instruction=instruction, goal_moved=moved, references=goal.objects
    )
    objects = plan.moved == moved and not plan.unknown
    start = {o.name: o.position for o in scene.objects}
    placements = objects and all(
        goal.objects[n][2] - start[n][2] > MOVED_M
        if n in plan.held
        else float(np.linalg.norm(plan.positions[n][:2] - np.array(goal.objects[n][:2])))
        <= PLACED_M
        for n in plan.moved
    )
    gripper = None
    if not moved:
        gap = float(np.linalg.norm(plan.flange - np.array(goal.gripper_pos)))
        gripper = gap <= PLACED_M
    return PlanScore(
        objects=objects,
        placements=placements,
        gripper=gripper,
        forms=not plan.unreadable,
        moved_by_goal=tuple(sorted(moved)),
        moved_by_plan=tuple(sorted(plan.moved)),
    )
