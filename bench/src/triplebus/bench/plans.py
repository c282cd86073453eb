"""What a simplifier's minimal tasks would do to the scene, checked against the task's goal.

The simplifier hands the solver a plan in the task forms its templates teach ("Pick up A.",
"Place A 0.10 m left of B.", "Stack A on B.", "Put A into MUG.", "Place A in the middle of B
and C.", "Move the gripper 0.05 m up of A.", "Open the gripper.", ...); the rules planner's
lower-case spelling of the same forms reads too, with its "to the left of", "in front of",
"behind" and "above"; its other phrasings do not. `follow_plan`
follows a plan's effect on the scene step by step, from the scene the simplifier saw:

- a pick-up puts the flange at the object and the object in the hand; it then moves with the
  flange until "Open the gripper." drops it below the flange, or a placement puts it down;
- a placement puts the object where its words say, relative to its reference (horizontally:
  it drops onto whatever is below), and leaves the gripper open above it;
- weighing an object ("Measure the mass of A.") leaves the flange 0.10 m above it and the
  gripper in its initial state, as the simulator's `get_obj_mass` does;
- a plan that moves an object ends at home, as the solver's conventions end such a program
  (`pri.reset_robot()`; so do 167 of the 170 LDIP1 reference programs that grab an object),
  unless it already does.

`score_plan` compares where that leaves the scene with the goal the benchmark scores against:

- **objects**: the plan moves exactly the objects the goal moved (more than 5 cm);
- **placements**: each of them ends within 7 cm of where the goal has it: horizontally for
  an object put down (it drops), in 3-D for one still in the hand;
- **gripper**: the gripper ends in the goal's state (open, closed, initial) and, where the
  goal moves no object, the flange within 3 cm of the goal's flange position (a move off by
  5 cm fails the benchmark);
- **right** = all of these that apply, and every task in a known form.

So a change of the simplifier's prompt or model can be measured on the simplify stage alone,
in seconds per task instead of minutes per episode. A failed episode whose plan is right was
lost after the simplify stage; one whose plan is wrong was lost at the latest there.

A placement's reference is taken where the goal has it when the plan never moves that object
itself (a stack slides and pushes the block below by centimetres), and where the plan has put
it otherwise, so a stack built in the wrong order is wrong. "The lightest (heaviest) of A, B
and C" is resolved by the scene's true masses (`masses`); without them, or with a tie, it
names nothing and the plan is wrong.

Frames: object positions are world coordinates; the flange is in the robot frame, whose base
stands at world (0, 0, 0.42) unrotated, so the flange pose `get_obj_pose` gives an object
(world z minus `OBJ_POSE_Z_OFFSET`, the grip point at the object's centre) is comparable with
the goal's `gripper_pos`, and an object in the hand is that far above the flange.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from triplebus.policy.api import DIRECTIONS, OBJ_POSE_Z_OFFSET
from triplebus.schemas import Goal, SceneObservation

__all__ = [
    "FLANGE_M",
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
PLACED_M = 0.07
"""An object ends right within this distance of its goal position: horizontally if put down,
in 3-D if still held. Looser than the benchmark's 5 cm of summed error, because the goal
holds what physics made of the placement: blocks dropped into a mug push each other (LDIP1
#198 leaves the first 6.2 cm off the mug's centre), a three-block stack slides and may
topple its base (#116). The price: a distance off by less than 7 cm passes, and so does a
stack built in the wrong order on the base the goal has (heights are not compared)."""
FLANGE_M = 0.03
"""The flange ends right within this distance (3-D) of the goal's flange position."""

_NAME = r"[A-Za-z0-9_]+"
_SLOT = rf"(?:the (?:lightest|heaviest) of {_NAME}(?:, {_NAME})* and {_NAME}|{_NAME})"
_D = r"(?P<d>[0-9]+(?:\.[0-9]+)?)"
_DIR = r"(?P<dir>forward|backward|left|right|up|down)"
_SAME_AS = {"above": "up", "over": "up", "below": "down"}  # the rules planner's words
_CHOICE = re.compile(
    rf"the (?P<which>lightest|heaviest) of (?P<names>{_NAME}(?:, {_NAME})* and {_NAME})",
    re.IGNORECASE,
)
_GRIP = np.array([0.0, 0.0, OBJ_POSE_Z_OFFSET])  # from the flange to a held object's centre

# (kind, pattern) in the order they are tried: the longer "Place" forms before the shorter.
_FORMS: list[tuple[str, re.Pattern[str]]] = [
    (kind, re.compile(f"^{pattern}$", re.IGNORECASE))  # the rules planner writes lower case
    for kind, pattern in [
        ("open", r"Open the gripper"),
        ("close", r"Close the gripper"),
        ("measure", rf"Measure the mass of (?P<obj>{_NAME})"),
        ("none", r"Say: .*"),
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
    frame) and the gripper's state, what it moved, what is still in the hand, and what could
    not be followed."""

    positions: dict[str, np.ndarray]
    flange: np.ndarray
    gripper: str
    moved: set[str] = field(default_factory=set)
    held: str = ""
    unreadable: list[str] = field(default_factory=list)  # tasks in no known form
    unknown: list[str] = field(default_factory=list)  # slots that name no scene object


@dataclass(frozen=True)
class PlanScore:
    """`score_plan`'s verdict. `gripper`: the gripper's state, and where the goal moves no
    object the flange's position too (otherwise that is the solver's convention, not the
    plan's)."""

    objects: bool
    placements: bool
    gripper: bool
    forms: bool
    moved_by_goal: tuple[str, ...]
    moved_by_plan: tuple[str, ...]

    @property
    def right(self) -> bool:
        return self.objects and self.placements and self.gripper and self.forms


# The rules planner's spellings of the same directions, rewritten before the forms are tried.
_PHRASES = [
    (re.compile(r" to the (left|right) of ", re.IGNORECASE), r" \1 of "),
    (re.compile(r" in front of ", re.IGNORECASE), " forward of "),
    (re.compile(r" behind ", re.IGNORECASE), " backward of "),
]


def _parse(task: str) -> tuple[str, dict[str, str]] | None:
    text = task.strip().rstrip(".")
    for phrase, plain in _PHRASES:
        text = phrase.sub(plain, text)
    for kind, pattern in _FORMS:
        m = pattern.fullmatch(text)
        if m is not None:
            return kind, {k: v for k, v in m.groupdict().items() if v is not None}
    return None


def _choose(slot: str, pos: Mapping[str, object], masses: Mapping[str, float] | None) -> str:
    """The scene object a slot names, "" if none: a name, or a mass choice decided by the true
    masses (all candidates' masses known, one extreme)."""
    choice = _CHOICE.fullmatch(slot)
    if choice is None:
        return slot if slot in pos else ""
    names = re.split(r", | and ", choice.group("names"))
    known = {n: masses[n] for n in names if masses and n in masses and n in pos}
    if len(known) != len(names):
        return ""
    best = (
        min(known.values()) if choice.group("which").lower() == "lightest" else max(known.values())
    )
    tied = [n for n, m in known.items() if m == best]
    return tied[0] if len(tied) == 1 else ""


def follow_plan(
    tasks: Sequence[str],
    scene: SceneObservation,
    *,
    references: Mapping[str, tuple[float, float, float]] | None = None,
    masses: Mapping[str, float] | None = None,
) -> FollowedPlan:
    """Follow `tasks` (the simplifier's minimal tasks) from `scene` (see the module doc).

    `references`: where an object stands when the plan places another relative to it and
    never moves it itself (default: the scene). `masses`: the true masses a mass choice is
    resolved by.
    """
    pos = {o.name: np.array(o.position, dtype=float) for o in scene.objects}
    home = np.array(scene.gripper_pos, dtype=float)
    out = FollowedPlan(positions=pos, flange=home.copy(), gripper=scene.gripper_state)
    steps = [_parse(t) for t in tasks]
    out.unreadable = [t for t, s in zip(tasks, steps, strict=True) if s is None]

    def resolve(slot: str) -> str:
        name = _choose(slot, pos, masses)
        if not name:
            out.unknown.append(slot)
        return name

    placed_by_plan = {
        _choose(s[1]["obj"], pos, masses) for s in steps if s is not None and "obj" in s[1]
    }
    refs: dict[str, np.ndarray] = {
        n: np.array(p, dtype=float)
        for n, p in (references or {}).items()
        if n not in placed_by_plan  # an object the plan moves stands where the plan put it
    }

    def at(name: str) -> np.ndarray:
        return refs.get(name, pos[name])

    start_z = {o.name: float(o.position[2]) for o in scene.objects}

    def move_flange(to: np.ndarray) -> None:
        out.flange = to
        if out.held:
            pos[out.held] = to + _GRIP

    def put(name: str, xy: np.ndarray) -> None:  # heights are not followed (see PLACED_M)
        pos[name] = np.array([xy[0], xy[1], start_z[name]])
        out.moved.add(name)
        out.held = ""
        out.flange = pos[name] - _GRIP
        out.gripper = "open"

    for step in steps:
        if step is None:
            continue
        kind, g = step
        word = _SAME_AS.get(g.get("dir", "").lower(), g.get("dir", "").lower())
        offset = float(g["d"]) * np.array(DIRECTIONS[word]) if word else np.zeros(3)
        if kind == "open":
            if out.held:  # it drops below the flange onto whatever is there
                flange = out.flange
                put(out.held, flange[:2])
                out.flange = flange  # the flange stays where it opened
            out.gripper = "open"
        elif kind == "measure" and (name := resolve(g["obj"])):
            # `get_obj_mass` weighs by lifting: it leaves the flange 0.10 m above the object
            # with the gripper back in its initial state
            move_flange(pos[name] - _GRIP + np.array([0.0, 0.0, 0.10]))
            out.gripper = "initial"
        elif kind == "close":
            out.gripper = "close"
        elif kind == "reset":
            move_flange(home.copy())
        elif kind == "grip_by":
            move_flange(out.flange + offset)
        elif kind == "grip_at" and (ref := resolve(g["ref"])):
            move_flange(at(ref) - _GRIP + offset)
        elif kind == "pick" and (name := resolve(g["obj"])):
            out.flange = pos[name] - _GRIP
            out.held, out.gripper = name, "close"
            out.moved.add(name)
        elif kind == "middle":
            name, a, b = resolve(g["obj"]), resolve(g["a"]), resolve(g["b"])
            if name and a and b:
                put(name, (at(a) + at(b)) / 2)
        elif kind == "offset":
            name, ref = resolve(g["obj"]), resolve(g["ref"])
            if name and ref:
                put(name, at(ref) + offset)
        elif kind == "on":
            name, ref = resolve(g["obj"]), resolve(g["ref"])
            if name and ref:
                put(name, at(ref))
    last = steps[-1] if steps else None
    if out.moved and not (last is not None and last[0] == "reset"):
        move_flange(home.copy())  # the reset the solver's conventions end such a program with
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
    tasks: Sequence[str],
    scene: SceneObservation,
    goal: Goal,
    *,
    masses: Mapping[str, float] | None = None,
) -> PlanScore:
    """How `tasks`, followed from `scene`, compare with `goal` (see the module doc)."""
    moved = goal_moved(scene, goal)
    plan = follow_plan(tasks, scene, references=goal.objects, masses=masses)
    objects = plan.moved == moved and not plan.unknown

    def lands(name: str) -> bool:
        where, target = plan.positions[name], np.array(goal.objects[name])
        if name != plan.held:  # put down: horizontally (see PLACED_M)
            where, target = where[:2], target[:2]
        return float(np.linalg.norm(where - target)) <= PLACED_M

    placements = objects and all(lands(n) for n in plan.moved)
    gripper = plan.gripper == goal.gripper_state  # the benchmark scores the state always
    if not moved:  # and the flange's position is the plan's only where no object moves
        gripper = gripper and (
            float(np.linalg.norm(plan.flange - np.array(goal.gripper_pos))) <= FLANGE_M
        )
    return PlanScore(
        objects=objects,
        placements=placements,
        gripper=gripper,
        forms=not plan.unreadable,
        moved_by_goal=tuple(sorted(moved)),
        moved_by_plan=tuple(sorted(plan.moved)),
    )
