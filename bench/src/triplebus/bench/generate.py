"""Generate LDIP-format task suites: every LDIP family (docs/ARCHITECTURE.md), implicit
references of every kind, reference code built from each task's meaning, goals grounded in
our simulator.

A task is built as meaning first — a list of clauses (`_Clause`) over resolved object names —
and then rendered twice: to an instruction through a vocabulary (`TRAIN` or `HELD_OUT`, whose
synonyms and sentence templates are disjoint) and to reference code following the LDIP
conventions (`grab` → move above the target, +0.10 m for a block / +0.15 m for a mug, with the
target's quaternion → `gripper_ctrl('open')`, and `reset_robot()` after the last placement;
relative moves from `get_current_pose()`; relations such as "closest" and weights computed at
run time by the code, as the published reference codes do). The goal of each task is the
state our simulator reaches by executing that code from a reset scene.

The held-out vocabulary exists to measure a planner (the `rules` backend in particular) on
phrasings it was not written against: generate with another seed and `vocab="held-out"`.
"""

from __future__ import annotations

import json
import random
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

from triplebus.policy.api import DIRECTIONS
from triplebus.services.sim.families import FAMILIES

__all__ = ["FAMILIES", "HELD_OUT", "TRAIN", "Vocab", "build_task", "generate_suite"]

"""The LDIP task families (docs/ARCHITECTURE.md; names as `triplebus.services.sim.families`)."""

_OBS_BLOCKS = {
    "red_block": ("red", "square"),
    "green_block": ("green", "triangle"),
    "blue_block": ("blue", "circle"),
    "yellow_block": ("yellow", "hexagon"),
}
_MUGS = ("white_mug", "black_mug")
_PARTIAL_MOVABLE = ("block1", "block2", "block3")
_PARTIAL_FIXED = "block4"


@dataclass(frozen=True)
class Vocab:
    """Words and sentence templates of one vocabulary. `{x}` slots are filled by the
    generator; every list is sampled uniformly."""

    name: str
    colour: dict[str, tuple[str, ...]]  # colour -> things of that colour
    colour_frames: tuple[str, ...]  # "{syn}" -> a block reference
    mug: dict[str, tuple[str, ...]]  # mug -> descriptions
    shape: dict[str, tuple[str, ...]]  # shape -> block descriptions
    closest: tuple[str, ...]
    farthest: tuple[str, ...]
    second_farthest: tuple[str, ...]
    weight: dict[str, tuple[str, ...]]  # lightest / heaviest / second_lightest / fixed
    open: tuple[str, ...]
    close: tuple[str, ...]
    reset: tuple[str, ...]
    move: tuple[str, ...]  # {dist} {dir}
    facing: tuple[str, ...]  # perspective prefix (mirrored directions)
    same_way: tuple[str, ...]  # perspective prefix (identity)
    above: tuple[str, ...]  # {dist} {obj}
    pick: tuple[str, ...]  # {obj}
    next_to: tuple[str, ...]  # {obj} {dist} {dir} {ref}
    middle: tuple[str, ...]  # {obj} {a} {b}
    in_mug: tuple[str, ...]  # {obj} {mug}
    stack: tuple[str, ...]  # {obj} {ref}
    chain: tuple[str, ...]  # {objs} {ref}  (in order)
    mug_chain: tuple[str, ...]  # {objs} {mug}
    joiners: tuple[str, ...]  # between two clauses of a combined task
    dirs: dict[str, tuple[str, ...]] = field(default_factory=dict)  # direction -> words


TRAIN = Vocab(
    name="train",
    colour={
        "red": ("blood", "apple", "strawberry", "tomato"),
        "green": ("grass", "leaf", "cucumber", "frog"),
        "blue": ("sky", "sea", "ocean"),
        "yellow": ("banana", "lemon", "butter"),
    },
    colour_frames=(
        "the {syn} colored block",
        "the block that is the color of {syn}",
        "the {syn}-colored cube",
    ),
    mug={
        "white_mug": ("the milk colored mug", "the snow-colored cup"),
        "black_mug": ("the night-colored mug", "the coal colored cup"),
    },
    shape={
        "circle": ("the block with no corners",),
        "triangle": ("the block whose interior angles add up to 180 degrees",),
        "hexagon": ("the block with the most corners",),
        "square": ("the block with four right angles",),
    },
    closest=("the block closest to {ref}",),
    farthest=("the block farthest from {ref}",),
    second_farthest=("the block that is the second farthest from {ref}",),
    weight={
        "lightest": ("the lightest block",),
        "heaviest": ("the heaviest movable block",),
        "second_lightest": ("the second lightest block",),
        "fixed": ("the fixed block",),
    },
    open=("Open the gripper.", "Please open your gripper."),
    close=("Close the gripper.", "Please close your gripper."),
    reset=("Reset the robot.", "Move the robot back to its home position."),
    move=("move the gripper {dist} {dir}", "move {dist} {dir}"),
    facing=("I am facing you, please",),
    same_way=("I am standing beside you and facing the same direction as you, please",),
    above=("Move the gripper {dist} above {obj}.", "Move the gripper to {dist} over {obj}."),
    pick=("Pick up {obj}.", "Grab {obj} and lift it."),
    next_to=("Put {obj} {dist} {dir} {ref}.", "Pick up {obj} and place it {dist} {dir} {ref}."),
    middle=("Place {obj} in the middle of {a} and {b}.",),
    in_mug=("Put {obj} into {mug}.", "Grab {obj} and place it in {mug}."),
    stack=("Stack {obj} on {ref}.", "Put {obj} on top of {ref}."),
    chain=("Stack {objs} on top of {ref} in order.",),
    mug_chain=("Put {objs} into {mug} in order.",),
    joiners=(", then ", ", and then "),
    dirs={
        "left": ("to the left of",),
        "right": ("to the right of",),
        "forward": ("in front of",),
        "backward": ("behind",),
        "m_left": ("to the left",),
        "m_right": ("to the right",),
        "m_forward": ("forward",),
        "m_backward": ("backward",),
        "m_up": ("up",),
        "m_down": ("down",),
    },
)

HELD_OUT = Vocab(
    name="held-out",
    colour={
        "red": ("ruby", "cherry", "crimson"),
        "green": ("emerald", "jade", "lime"),
        "blue": ("cobalt", "sapphire", "denim"),
        "yellow": ("canary", "mustard", "sunflower"),
    },
    colour_frames=("the {syn}-hued block", "the block painted {syn}", "the {syn}-toned cube"),
    mug={
        "white_mug": ("the ivory mug", "the pearl-coloured cup"),
        "black_mug": ("the ink-coloured mug", "the soot-colored cup"),
    },
    shape={
        "circle": ("the rounded block",),
        "triangle": ("the three-cornered block",),
        "hexagon": ("the six-sided block",),
        "square": ("the box-shaped block",),
    },
    closest=("the block nearest to {ref}",),
    farthest=("the block furthest away from {ref}",),
    second_farthest=("the block ranked second by distance from {ref}, counting from the furthest",),
    weight={
        "lightest": ("the block that weighs the least",),
        "heaviest": ("the weightiest block that can still be moved",),
        "second_lightest": ("the block with the second smallest mass",),
        "fixed": ("the block welded to the table",),
    },
    open=("Spread your fingers apart.", "Let the gripper jaws open wide."),
    close=("Shut your fingers.", "Bring the gripper jaws together."),
    reset=("Return your arm to where it started.", "Go back to the starting pose."),
    move=("shift your hand {dist} {dir}", "slide the end effector {dist} {dir}"),
    facing=("We are face to face; please",),
    same_way=("I stand next to you looking where you look; please",),
    above=("Hover your hand {dist} over {obj}.", "Bring the end effector {dist} above {obj}."),
    pick=("Lift {obj} off the table.", "Take hold of {obj} and raise it."),
    next_to=("Set {obj} down {dist} {dir} {ref}.", "Carry {obj} to a spot {dist} {dir} {ref}."),
    middle=("Drop {obj} halfway between {a} and {b}.",),
    in_mug=("Drop {obj} inside {mug}.", "Deposit {obj} in {mug}."),
    stack=("Balance {obj} on {ref}.", "Set {obj} down on {ref}."),
    chain=("Build a tower on {ref} from {objs}, bottom to top.",),
    mug_chain=("Fill {mug} with {objs}, one after another.",),
    joiners=("; after that, ", ". Once done, "),
    dirs={
        "left": ("on the left side of",),
        "right": ("on the right side of",),
        "forward": ("farther from you than",),
        "backward": ("closer to you than",),
        "m_left": ("leftward",),
        "m_right": ("rightward",),
        "m_forward": ("away from your base",),
        "m_backward": ("toward your base",),
        "m_up": ("upward",),
        "m_down": ("downward",),
    },
)

_VOCABS = {"train": TRAIN, "held-out": HELD_OUT}

# Direction words as the robot API defines them (base frame: +x forward, +y left, +z up).
_MOVE = {w: DIRECTIONS[w] for w in ("left", "right", "forward", "backward", "up", "down")}
_OFFSET = {w: DIRECTIONS[w][:2] for w in ("left", "right", "forward", "backward")}
_MIRROR = {"left": "right", "right": "left"}
_MAX_REDRAWS = 10


# --- references: meaning (resolved name or a run-time rule) + words ---------------------------


@dataclass(frozen=True)
class _Ref:
    """An object as the task means it: a literal name, or a rule the code evaluates."""

    words: str
    name: str = ""  # literal object name
    rule: str = ""  # closest | farthest | second_farthest | lightest | heaviest | second_lightest
    anchor: str = ""  # reference object of a distance rule
    kind: str = "explicit"  # explicit | colour | mug | shape | relative | weight

    @property
    def implicit(self) -> bool:
        return self.kind != "explicit"


class _Gen:
    """Sampling state of one suite."""

    def __init__(self, scene: str, vocab: Vocab, rng: random.Random, p_implicit: float) -> None:
        self.scene, self.v, self.rng, self.p = scene, vocab, rng, p_implicit

    def pick(self, xs: Sequence[str]) -> str:
        return xs[self.rng.randrange(len(xs))]

    def dist(self, lo: int = 10, hi: int = 20) -> tuple[float, str]:
        cm = self.rng.choice([c for c in (5, 10, 12, 15, 20) if lo <= c <= hi])
        if self.rng.random() < 0.3:
            return cm / 100, f"{cm / 100:.2f}".rstrip("0") + "m"
        return cm / 100, f"{cm}cm" if self.rng.random() < 0.5 else f"{cm} cm"

    # object references

    def block(
        self, exclude: Sequence[str] = (), *, movable: bool = True, allow_rule: bool = True
    ) -> _Ref:
        if self.scene == "partial":
            return self._partial_block(exclude, movable, allow_rule)
        names = [n for n in _OBS_BLOCKS if n not in exclude]
        name = self.pick(names)
        colour, shape = _OBS_BLOCKS[name]
        if self.rng.random() >= self.p:
            if self.rng.random() < 0.75:
                return _Ref(f"the {colour} block", name=name)
            return _Ref(f"the {shape} block", name=name)
        kind = self.rng.choice(["colour", "colour", "shape"])
        if kind == "colour":
            syn = self.pick(self.v.colour[colour])
            return _Ref(self.pick(self.v.colour_frames).format(syn=syn), name=name, kind="colour")
        return _Ref(self.pick(self.v.shape[shape]), name=name, kind="shape")

    def _partial_block(self, exclude: Sequence[str], movable: bool, allow_rule: bool) -> _Ref:
        pool = [
            n
            for n in (*_PARTIAL_MOVABLE, *(() if movable else (_PARTIAL_FIXED,)))
            if n not in exclude
        ]
        if allow_rule and self.rng.random() < self.p:
            # Weight rules resolve over the movable blocks; only use one whose answer is free.
            masses = {"block1": 0.01, "block2": 0.03, "block3": 0.05}
            ordered = sorted(masses, key=masses.__getitem__)
            options = {
                "lightest": ordered[0],
                "second_lightest": ordered[1],
                "heaviest": ordered[-1],
            }
            if not movable:
                options["fixed"] = _PARTIAL_FIXED
            free = [r for r, n in options.items() if n not in exclude]
            if free:
                rule = self.pick(free)
                words = self.pick(self.v.weight[rule])
                if rule == "fixed":
                    return _Ref(words, name=_PARTIAL_FIXED, kind="weight")
                return _Ref(words, name=options[rule], rule=rule, kind="weight")
        name = self.pick(pool) if pool else "block1"
        return _Ref(name, name=name)

    def mug(self) -> _Ref:
        name = self.pick(_MUGS)
        if self.rng.random() < self.p:
            return _Ref(self.pick(self.v.mug[name]), name=name, kind="mug")
        return _Ref(f"the {name.split('_')[0]} mug", name=name)

    def relative(self, exclude: Sequence[str] = ()) -> _Ref:
        """A block chosen by its distance to another (observable scene)."""
        anchor = self.block(exclude)
        rule = self.pick(["closest", "farthest", "second_farthest"])
        words = self.pick(getattr(self.v, rule)).format(ref=anchor.words)
        return _Ref(words, rule=rule, anchor=anchor.name, kind="relative")


# --- clauses: meaning -> code ---------------------------------------------------------------


@dataclass(frozen=True)
class _Clause:
    op: str  # open close reset move above pick next middle mug stack
    obj: _Ref | None = None
    ref: _Ref | None = None
    ref2: _Ref | None = None
    dist: float = 0.0
    direction: str = ""
    moves: tuple[tuple[float, str], ...] = ()
    text: str = ""

    @property
    def places(self) -> bool:
        return self.op in ("next", "middle", "mug", "stack")


def _var(name: str) -> str:
    return name.removesuffix("_block").removesuffix("_mug") if name else "obj"


class _Code:
    """Reference code being written, LDIP style."""

    def __init__(self, scene: str) -> None:
        self.scene = scene
        self.lines: list[str] = []
        self.rules = 0

    def resolve(self, ref: _Ref) -> str:
        """A Python expression naming the object: a literal, or a variable the code computes."""
        if not ref.rule:
            return repr(ref.name)
        self.rules += 1
        var = f"target{self.rules}"
        if ref.kind == "relative":
            a = ref.anchor
            others = [n for n in _OBS_BLOCKS if n != a]
            self.lines.append(f"{_var(a)}_pos, {_var(a)}_quat = pri.get_obj_pose('{a}')")
            for n in others:
                self.lines.append(f"{_var(n)}_pos, {_var(n)}_quat = pri.get_obj_pose('{n}')")
            items = ", ".join(
                f"'{n}': np.linalg.norm({_var(a)}_pos - {_var(n)}_pos)" for n in others
            )
            self.lines.append(f"distances = {{{items}}}")
            self.lines.append("ranked = sorted(distances.items(), key=lambda item: item[1])")
            pick = {"closest": 0, "farthest": -1, "second_farthest": -2}[ref.rule]
            self.lines.append(f"{var} = ranked[{pick}][0]")
            return var
        # weight rules: measure the movable blocks (the simulator lifts each one to weigh it)
        items = ", ".join(f"'{n}': pri.get_obj_mass('{n}')" for n in _PARTIAL_MOVABLE)
        self.lines.append(f"masses = {{{items}}}")
        self.lines.append("by_mass = sorted(masses.items(), key=lambda item: item[1])")
        pick = {"lightest": 0, "second_lightest": 1, "heaviest": -1}[ref.rule]
        self.lines.append(f"{var} = by_mass[{pick}][0]")
        return var

    def pose(self, expr: str, ref: _Ref | None = None) -> tuple[str, str]:
        if expr.startswith("'"):
            v = _var(expr.strip("'"))
            self.lines.append(f"{v}_pos, {v}_quat = pri.get_obj_pose({expr})")
            return f"{v}_pos", f"{v}_quat"
        self.lines.append(f"{expr}_pos, {expr}_quat = pri.get_obj_pose({expr})")
        return f"{expr}_pos", f"{expr}_quat"

    def add(self, c: _Clause) -> None:
        L = self.lines
        match c.op:
            case "open" | "close":
                L.append(f"pri.gripper_ctrl('{c.op}')")
            case "reset":
                L.append("pri.reset_robot()")
            case "move":
                L.append("current_pos, current_quat = pri.get_current_pose()")
                prev = "current_pos"
                for i, (d, direction) in enumerate(c.moves, start=1):
                    vec = ", ".join(_num(x * d) for x in _MOVE[direction])
                    name = "target_pos" if i == 1 else f"target_pos{i}"
                    L.append(f"{name} = {prev} + np.array([{vec}])")
                    L.append(f"pri.move({name}, current_quat)")
                    prev = name
            case "above":
                assert c.obj is not None
                pos, quat = self.pose(self.resolve(c.obj))
                L.append(f"target_pos = {pos} + np.array([0, 0, {_num(c.dist)}])")
                L.append(f"pri.move(target_pos, {quat})")
            case "pick":
                assert c.obj is not None
                L.append(f"pri.grab({self.resolve(c.obj)})")
            case "next":
                assert c.obj is not None and c.ref is not None
                top = self.resolve(c.obj)
                L.append(f"pri.grab({top})")
                pos, quat = self.pose(self.resolve(c.ref))
                dx, dy = _OFFSET[c.direction]
                off = f"{_num(dx * c.dist)}, {_num(dy * c.dist)}, 0.1"
                L.append(f"target_pos = {pos} + np.array([{off}])")
                L.append(f"pri.move(target_pos, {quat})")
                L.append("pri.gripper_ctrl('open')")
            case "middle":
                assert c.obj is not None and c.ref is not None and c.ref2 is not None
                a_pos, a_quat = self.pose(self.resolve(c.ref))
                b_pos, _ = self.pose(self.resolve(c.ref2))
                top = self.resolve(c.obj)
                L.append(f"mid_pos = ({a_pos} + {b_pos}) / 2")
                L.append("mid_pos[2] += 0.1")
                L.append(f"pri.grab({top})")
                L.append(f"pri.move(mid_pos, {a_quat})")
                L.append("pri.gripper_ctrl('open')")
            case "mug" | "stack":
                assert c.obj is not None and c.ref is not None
                top = self.resolve(c.obj)
                L.append(f"pri.grab({top})")
                pos, quat = self.pose(self.resolve(c.ref))
                up = 0.15 if c.op == "mug" else 0.1
                L.append(f"target_pos = {pos} + np.array([0, 0, {_num(up)}])")
                L.append(f"pri.move(target_pos, {quat})")
                L.append("pri.gripper_ctrl('open')")
            case _:
                raise AssertionError(c.op)

    def text(self) -> str:
        return "\n".join(self.lines)


def _num(x: float) -> str:
    r = round(x, 4)
    return "0" if r == 0 else f"{r:g}"


# --- clauses: sampling + words --------------------------------------------------------------


def _move_clause(g: _Gen, steps: int, perspective: str = "") -> _Clause:
    v = g.v
    moves: list[tuple[float, str]] = []
    words: list[str] = []
    dz = 0.0  # the arm reaches about 12 cm below its home height
    for _ in range(steps):
        options = (
            ["left", "right"]
            if perspective
            else ["left", "right", "forward", "backward", "up", "down"]
        )
        spoken = g.pick(options)
        d, dtext = g.dist(5, 10 if spoken == "down" else 20)
        if spoken == "down" and dz - d < -0.12:
            spoken = "up"
        dz += d if spoken == "up" else -d if spoken == "down" else 0.0
        if perspective == "facing":
            actual = _MIRROR[spoken]
            words.append(
                f"move your gripper {dtext} to my {spoken}"
                if v is TRAIN
                else f"shift your hand {dtext} toward my {spoken}"
            )
        elif perspective == "same":
            actual = spoken
            words.append(
                f"move your gripper {dtext} to my {spoken}"
                if v is TRAIN
                else f"shift your hand {dtext} toward my {spoken}"
            )
        else:
            actual = spoken
            words.append(g.pick(v.move).format(dist=dtext, dir=g.pick(v.dirs[f"m_{spoken}"])))
        moves.append((d, actual))
    joined = (
        words[0] if len(words) == 1 else ", then ".join(words[:-1]) + ", and finally " + words[-1]
    )
    if perspective:
        prefix = g.pick(v.facing if perspective == "facing" else v.same_way)
        text = f"{prefix} {joined}."
    else:
        text = joined[0].upper() + joined[1:] + "."
    return _Clause("move", moves=tuple(moves), text=text)


def _obj_or_relative(g: _Gen, exclude: Sequence[str] = ()) -> _Ref:
    if g.scene == "observable" and g.rng.random() < g.p / 2:
        return g.relative(exclude)
    return g.block(exclude)


def _names(*refs: _Ref | None) -> list[str]:
    return [r.name for r in refs if r is not None and r.name]


def _clause(g: _Gen, family: str) -> _Clause:
    v = g.v
    match family:
        case "open_close_reset":
            op = g.pick(["open", "close", "reset"])
            return _Clause(op, text=g.pick(getattr(v, op)))
        case "gripper_move":
            r = g.rng.random()
            if r < 0.25:
                return _move_clause(g, 1, "facing")
            if r < 0.35:
                return _move_clause(g, 1, "same")
            return _move_clause(g, g.rng.choice([1, 1, 2, 3]))
        case "move_to_object":
            obj = g.mug() if g.rng.random() < 0.3 else _obj_or_relative(g)
            d, dtext = g.dist(10, 20)
            return _Clause(
                "above", obj=obj, dist=d, text=g.pick(v.above).format(dist=dtext, obj=obj.words)
            )
        case "pick_up":
            obj = _obj_or_relative(g)
            return _Clause("pick", obj=obj, text=g.pick(v.pick).format(obj=obj.words))
        case "place_next_to":
            obj = g.block()
            ref = (
                g.mug()
                if g.rng.random() < 0.25
                else g.block(_names(obj), movable=False, allow_rule=False)
            )
            d, dtext = g.dist(10, 15)
            direction = g.pick(list(_OFFSET))
            text = g.pick(v.next_to).format(
                obj=obj.words, dist=dtext, ref=ref.words, dir=g.pick(v.dirs[direction])
            )
            return _Clause("next", obj=obj, ref=ref, dist=d, direction=direction, text=text)
        case "place_middle":
            obj = g.block()
            a = g.block(_names(obj), movable=False, allow_rule=False)
            b = (
                g.mug()
                if g.rng.random() < 0.3
                else g.block(_names(obj, a), movable=False, allow_rule=False)
            )
            return _Clause(
                "middle",
                obj=obj,
                ref=a,
                ref2=b,
                text=g.pick(v.middle).format(obj=obj.words, a=a.words, b=b.words),
            )
        case "put_in_mug":
            obj, mug = g.block(), g.mug()
            return _Clause(
                "mug", obj=obj, ref=mug, text=g.pick(v.in_mug).format(obj=obj.words, mug=mug.words)
            )
        case "stack_on_block":
            obj = g.block()
            ref = g.block(_names(obj), movable=False, allow_rule=False)
            return _Clause(
                "stack", obj=obj, ref=ref, text=g.pick(v.stack).format(obj=obj.words, ref=ref.words)
            )
    raise AssertionError(family)


def _chain(g: _Gen, on_mug: bool) -> tuple[list[_Clause], str]:
    """Stack 2-3 blocks in order on a block (or into a mug, then on each other)."""
    n = 2 if g.scene == "partial" else g.rng.choice([2, 2, 3])
    base = g.mug() if on_mug else g.block(movable=False, allow_rule=False)
    tops: list[_Ref] = []
    for _ in range(n):
        tops.append(g.block(_names(base, *tops), allow_rule=False))
    words = [t.words for t in tops]
    objs = ", ".join(words[:-1]) + " and " + words[-1]
    text = g.pick(v_ := (g.v.mug_chain if on_mug else g.v.chain))
    text = text.format(objs=objs, ref=base.words, mug=base.words)
    del v_
    clauses = []
    below = base
    for i, t in enumerate(tops):
        op = "mug" if on_mug and i == 0 else "stack"
        clauses.append(_Clause(op, obj=t, ref=below))
        below = t
    return clauses, text


def build_task(g: _Gen, family: str) -> tuple[str, str, list[str]]:
    """(instruction, reference code, implicit kinds) of one task of `family`."""
    code = _Code(g.scene)
    if family in ("stack_on_mug",) or (family == "stack_on_block" and g.rng.random() < 0.5):
        clauses, text = _chain(g, on_mug=family == "stack_on_mug")
        if family == "stack_on_mug" and g.rng.random() < 0.3:
            clauses, text = _chain_mug_then(g)
    elif family == "combined":
        first = _clause(g, g.pick(["place_next_to", "put_in_mug", "stack_on_block", "pick_up"]))
        second_family = g.pick(
            ["stack_on_block", "put_in_mug", "gripper_move", "move_to_object", "open_close_reset"]
        )
        used = _names(first.obj)
        for _ in range(20):
            second = _clause(g, second_family)
            if not second.obj or second.obj.name not in used:
                break
        if first.op == "pick" and second.places:
            # A held block would be dropped by the next grab: after a pick, only move on.
            second = _clause(g, g.pick(["gripper_move", "move_to_object"]))
        clauses = [first, second]
        j = g.pick(g.v.joiners)
        second_text = second.text[0].lower() + second.text[1:]
        text = first.text.rstrip(".") + j + second_text
    else:
        clauses = [_clause(g, family)]
        text = clauses[0].text
    for c in clauses:
        code.add(c)
    last_places = clauses[-1].places or clauses[-1].op == "pick"
    if last_places:
        code.lines.append("pri.reset_robot()")
    kinds = sorted(
        {r.kind for c in clauses for r in (c.obj, c.ref, c.ref2) if r is not None and r.implicit}
    )
    cues = ("facing", "face to face", "looking where you look", "same direction")
    if any(c.op == "move" and any(q in c.text.lower() for q in cues) for c in clauses):
        kinds.append("perspective")
    return text, code.text() + "\n", kinds


def _chain_mug_then(g: _Gen) -> tuple[list[_Clause], str]:
    """'Put A into the mug, then stack B on A' (a mug chain in two sentences)."""
    mug = g.mug()
    a = g.block(allow_rule=False)
    b = g.block(_names(a), allow_rule=False)
    first = g.pick(g.v.in_mug).format(obj=a.words, mug=mug.words)
    second = g.pick(g.v.stack).format(obj=b.words, ref=a.words)
    text = first.rstrip(".") + g.pick(g.v.joiners) + second[0].lower() + second[1:]
    return [_Clause("mug", obj=a, ref=mug), _Clause("stack", obj=b, ref=a)], text


def _plan(n: int, rng: random.Random) -> list[str]:
    """Families for n tasks: every family at least once (n >= 10), the rest weighted roughly
    as LDIP1_v1's counts (docs/ARCHITECTURE.md)."""
    weights = {
        "open_close_reset": 4,
        "gripper_move": 24,
        "move_to_object": 26,
        "pick_up": 12,
        "place_next_to": 28,
        "place_middle": 4,
        "put_in_mug": 16,
        "stack_on_block": 28,
        "stack_on_mug": 36,
        "combined": 34,
    }
    fams = list(FAMILIES[: min(n, len(FAMILIES))])
    rest = rng.choices(list(weights), weights=list(weights.values()), k=max(0, n - len(fams)))
    out = fams + rest
    rng.shuffle(out)
    return out


def generate_suite(
    *,
    n: int,
    seed: int = 0,
    scene: Literal["observable", "partial"] | str = "observable",
    vocab: str = "train",
    layout_seed: int | None = None,
    workers: int = 2,
    p_implicit: float = 0.5,
) -> list[dict[str, Any]]:
    """Generate `n` tasks and ground their goals in our simulator.

    Args:
        n: number of tasks (every family appears when n >= 10).
        seed: sampling seed (same seed, same suite).
        scene: ``observable`` or ``partial`` (look-alike blocks, weights, one fixed block).
        vocab: ``train`` or ``held-out`` (disjoint synonyms and templates).
        layout_seed: a randomized layout of the sim (recorded per task); None: published.
        workers: sandboxes executing the reference codes.
        p_implicit: chance that a reference is implicit.

    Returns:
        LDIP-format dicts (`instruction`, fenced `code`, `goal_pos` JSON string) plus
        `family`, `scene`, `vocab`, `implicit` (kinds) and, with a layout seed, `layout_seed`.

    Raises:
        RuntimeError: a reference code still failed in the simulator after redrawing the task
            `_MAX_REDRAWS` times (the message has the code and the error).
    """
    from concurrent.futures import ThreadPoolExecutor

    from triplebus.services.sim import SandboxPool, load_scene
    from triplebus.services.sim.reground import goal_to_ldip

    if vocab not in _VOCABS:
        raise ValueError(f"vocab {vocab!r}: expected one of {sorted(_VOCABS)}")
    rng = random.Random(f"{seed}/{scene}/{vocab}")
    g = _Gen(scene, _VOCABS[vocab], rng, p_implicit)
    drafts = [(family, *build_task(g, family)) for family in _plan(n, rng)]
    spec = load_scene(scene)
    if layout_seed is not None:
        spec = spec.randomized(layout_seed)
    outcomes: list[Any] = [None] * len(drafts)
    todo = list(range(len(drafts)))
    with SandboxPool(max(1, workers)) as pool, ThreadPoolExecutor(max(1, workers)) as ex:
        for _ in range(_MAX_REDRAWS):
            got = list(
                ex.map(
                    lambda i: pool.execute(
                        drafts[i][2], scene=scene, layout_seed=layout_seed, timeout_s=60.0
                    ),
                    todo,
                )
            )
            failed = []
            for i, out in zip(todo, got, strict=True):
                outcomes[i] = out
                if not out.ok or out.final_state is None:
                    failed.append(i)
            if not failed:
                break
            # A meaning the arm cannot carry out (a target out of reach, say) is drawn again
            # in the same family: every goal must be one our simulator reaches.
            for i in failed:
                drafts[i] = (drafts[i][0], *build_task(g, drafts[i][0]))
            todo = failed
    tasks = []
    for (family, text, code, kinds), out in zip(drafts, outcomes, strict=True):
        if not out.ok or out.final_state is None:
            raise RuntimeError(
                f"reference code failed in the simulator ({out.error_kind}: "
                f"{out.error_message}, line {out.error_line}):\n{code}"
            )
        task: dict[str, Any] = {
            "instruction": text,
            "code": f"```python\n{code}```",
            "goal_pos": goal_to_ldip(out.final_state, spec),
            "family": family,
            "scene": scene,
            "vocab": vocab,
            "implicit": kinds,
        }
        if layout_seed is not None:
            task["layout_seed"] = layout_seed
        tasks.append(task)
    return tasks


def vocabulary_words(v: Vocab) -> set[str]:
    """Every synonym, description and template phrase of a vocabulary (disjointness checks)."""
    out: set[str] = set()
    for d in (v.colour, v.mug, v.shape, v.weight, v.dirs):
        for words in d.values():
            out.update(words)
    for syns in v.colour.values():
        out.update(syns)
    for name in (
        "colour_frames",
        "closest",
        "farthest",
        "second_farthest",
        "open",
        "close",
        "reset",
        "move",
        "facing",
        "same_way",
        "above",
        "pick",
        "next_to",
        "middle",
        "in_mug",
        "stack",
        "chain",
        "mug_chain",
        "joiners",
    ):
        out.update(getattr(v, name))
    return out


if __name__ == "__main__":  # pragma: no cover - a quick look at a few tasks
    gen = _Gen("observable", TRAIN, random.Random(0), 0.5)
    for fam in FAMILIES:
        t, c, k = build_task(gen, fam)
        print(json.dumps({"family": fam, "instruction": t, "implicit": k}))
        print(c)
