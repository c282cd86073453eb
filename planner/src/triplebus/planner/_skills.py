"""Higher-level skills: the functions the rules summarizer abstracts, and how the rules solver
recognises and calls a learned API (its own or another model's) for an action.
"""

from __future__ import annotations

import ast
import re
from dataclasses import dataclass

from triplebus.policy.parse import parse
from triplebus.schemas import ApiDef

__all__ = ["SKILLS", "Skill", "api_params", "direction_words", "find_api"]

# Canonical direction -> words an API might accept for it.
_DIR_SYNONYMS = {
    "left": ("left",),
    "right": ("right",),
    "forward": ("forward", "front", "ahead", "forwards"),
    "backward": ("backward", "back", "behind", "backwards"),
    "up": ("upward", "up", "above", "upwards"),
    "down": ("downward", "down", "below", "downwards"),
}
_LDIP_DIRECTIONS = {
    "left": "left",
    "right": "right",
    "forward": "forward",
    "backward": "backward",
    "up": "upward",
    "down": "downward",
}


@dataclass(frozen=True)
class Skill:
    """A reusable function the summarizer can propose for one kind of action."""

    kind: str  # PlaceOn | PlaceRel | PlaceMiddle | MoveRel | MoveToObj
    name: str
    params: tuple[str, ...]
    doc: str
    source: str
    name_pattern: str  # how a learned API of this kind is recognised by name

    def signature(self) -> str:
        return f"{self.name}({', '.join(self.params)})"

    def api(self) -> ApiDef:
        return ApiDef(
            name=self.name,
            signature=self.signature(),
            doc=self.doc,
            source=self.source,
            builtin=False,
        )


_OFFSETS = """    offsets = {
        'left': [0, 1, 0], 'right': [0, -1, 0], 'forward': [1, 0, 0],
        'backward': [-1, 0, 0], 'up': [0, 0, 1], 'down': [0, 0, -1],
    }
"""

SKILLS: dict[str, Skill] = {
    "PlaceOn": Skill(
        kind="PlaceOn",
        name="stack_object_on_object",
        params=("top", "base"),
        doc="Grab `top` and release it above `base`: 0.15 m above a mug (it drops in), "
        "0.10 m above a block (it lands on top).",
        source=(
            "def stack_object_on_object(top, base):\n"
            "    pri.grab(top)\n"
            "    base_pos, base_quat = pri.get_obj_pose(base)\n"
            "    height = 0.15 if 'mug' in base else 0.1\n"
            "    pri.move(base_pos + np.array([0, 0, height]), base_quat)\n"
            "    pri.gripper_ctrl('open')\n"
        ),
        name_pattern=r"stack|(?:put|place|drop).*(?:on|in|into|onto)(?:_|$)",
    ),
    "PlaceRel": Skill(
        kind="PlaceRel",
        name="place_object_next_to",
        params=("obj", "ref", "direction", "distance"),
        doc="Grab `obj` and put it down `distance` metres from `ref` towards `direction` "
        "('left', 'right', 'forward', 'backward'), releasing it 0.10 m above the table "
        "spot.",
        source=(
            "def place_object_next_to(obj, ref, direction, distance):\n"
            + _OFFSETS
            + "    pri.grab(obj)\n"
            "    ref_pos, ref_quat = pri.get_obj_pose(ref)\n"
            "    target = ref_pos + distance * np.array(offsets[direction]) "
            "+ np.array([0, 0, 0.1])\n"
            "    pri.move(target, ref_quat)\n"
            "    pri.gripper_ctrl('open')\n"
        ),
        name_pattern=r"next_to|beside|relative_to|offset|pick_and_place_next",
    ),
    "PlaceMiddle": Skill(
        kind="PlaceMiddle",
        name="place_object_between",
        params=("obj", "first", "second"),
        doc="Grab `obj` and release it 0.10 m above the midpoint of `first` and `second`.",
        source=(
            "def place_object_between(obj, first, second):\n"
            "    first_pos, first_quat = pri.get_obj_pose(first)\n"
            "    second_pos, _ = pri.get_obj_pose(second)\n"
            "    mid = (first_pos + second_pos) / 2 + np.array([0, 0, 0.1])\n"
            "    pri.grab(obj)\n"
            "    pri.move(mid, first_quat)\n"
            "    pri.gripper_ctrl('open')\n"
        ),
        name_pattern=r"between|middle|midpoint",
    ),
    "MoveToObj": Skill(
        kind="MoveToObj",
        name="move_gripper_near_object",
        params=("obj", "direction", "distance"),
        doc="Move the gripper to `obj`'s pose offset by `distance` metres towards `direction` "
        "('left', 'right', 'forward', 'backward', 'up', 'down'), with `obj`'s orientation.",
        source=(
            "def move_gripper_near_object(obj, direction, distance):\n"
            + _OFFSETS
            + "    obj_pos, obj_quat = pri.get_obj_pose(obj)\n"
            "    pri.move(obj_pos + distance * np.array(offsets[direction]), obj_quat)\n"
        ),
        name_pattern=r"gripper.*(?:near|to|above|over|relative).*obj|move_to_object|"
        r"move_above",
    ),
    "MoveRel": Skill(
        kind="MoveRel",
        name="move_gripper_by",
        params=("direction", "distance"),
        doc="Move the gripper `distance` metres from where it is towards `direction` "
        "('left', 'right', 'forward', 'backward', 'up', 'down'), keeping its orientation.",
        source=(
            "def move_gripper_by(direction, distance):\n"
            + _OFFSETS
            + "    pos, quat = pri.get_current_pose()\n"
            "    pri.move(pos + distance * np.array(offsets[direction]), quat)\n"
        ),
        name_pattern=r"move_gripper_(?:by|orientation|direction|relative)|move_relative",
    ),
}


def api_params(api: ApiDef) -> list[str]:
    """Parameter names of an API, from its source if it parses, else from its signature."""
    if api.source:
        try:
            tree = parse(api.source)
        except SyntaxError:
            tree = None
        if tree is not None:
            for node in tree.body:
                if isinstance(node, ast.FunctionDef) and node.name == api.name:
                    return [a.arg for a in node.args.args]
    m = re.search(r"\((.*)\)", api.signature)
    if not m or not m.group(1).strip():
        return []
    return [p.split(":")[0].split("=")[0].strip() for p in m.group(1).split(",")]


def direction_words(api: ApiDef) -> dict[str, str] | None:
    """Canonical direction -> the word this API accepts, read from its string literals.

    None when the API's vocabulary cannot be determined (then the solver does not use it).
    """
    if not api.source:
        # The encapsulated LDIP APIs shipped without source use the LDIP words.
        if api.name in {"move_gripper_orientation", "pick_and_place_next_to"}:
            return dict(_LDIP_DIRECTIONS)
        return None
    literals = set(re.findall(r"['\"]([a-z]+)['\"]", api.source))
    out: dict[str, str] = {}
    for canon, words in _DIR_SYNONYMS.items():
        for w in words:
            if w in literals:
                out[canon] = w
                break
    return out or None


def find_api(kind: str, apis: list[ApiDef], banned: set[str]) -> ApiDef | None:
    """A learned (non-built-in) API that performs `kind`, if one is offered."""
    skill = SKILLS.get(kind)
    if skill is None:
        return None
    for api in apis:
        if api.builtin or api.name in banned:
            continue
        if len(api_params(api)) != len(skill.params):
            continue
        if api.name == skill.name or re.search(skill.name_pattern, api.name):
            if kind in {"PlaceRel", "MoveToObj", "MoveRel"} and direction_words(api) is None:
                continue
            return api
    return None
