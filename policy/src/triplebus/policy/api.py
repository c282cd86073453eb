"""The built-in robot API as data: names, signatures, docs, parameters and return kinds.

Everything that needs the `pri` contract reads it here: the static check and the pre-flight,
the prompts, the simulator that implements it and the isolated policy process that forwards
each call to the simulator. Only the standard library is imported (the policy process loads
this module inside its sandbox).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

if TYPE_CHECKING:
    from triplebus.schemas import ApiDef

__all__ = [
    "API_DOCS",
    "API_PARAMS",
    "API_RETURNS",
    "BUILTIN_API_NAMES",
    "DIRECTIONS",
    "ENCAPSULATED_API_NAMES",
    "OBJ_POSE_Z_OFFSET",
    "builtin_api_defs",
]

OBJ_POSE_Z_OFFSET = 0.31
"""`get_obj_pose` z = world z - 0.31: the flange target putting the grip point on the object."""

DIRECTIONS: dict[str, tuple[float, float, float]] = {
    "forward": (1.0, 0.0, 0.0), "front": (1.0, 0.0, 0.0),
    "backward": (-1.0, 0.0, 0.0), "back": (-1.0, 0.0, 0.0), "behind": (-1.0, 0.0, 0.0),
    "left": (0.0, 1.0, 0.0), "right": (0.0, -1.0, 0.0),
    "upward": (0.0, 0.0, 1.0), "up": (0.0, 0.0, 1.0),
    "downward": (0.0, 0.0, -1.0), "down": (0.0, 0.0, -1.0),
}  # fmt: skip
"""Direction words accepted by the relative-move APIs (base frame)."""

API_DOCS: dict[str, tuple[str, str]] = {
    "gripper_ctrl": ("gripper_ctrl(command)", "command 'open' or 'close'; waits ~1 s."),
    "move": (
        "move(position, quaternion)",
        "move the flange to a base-frame position [x, y, z] and orientation [w, x, y, z].",
    ),
    "get_current_pose": ("get_current_pose()", "(position, quaternion) of the flange."),
    "get_obj_pose": (
        "get_obj_pose(name)",
        "(position, quaternion) putting the grip point at the object's centre.",
    ),
    "reset_robot": ("reset_robot()", "move to the home pose; the gripper is left as it is."),
    "grab": ("grab(name)", "open, move above the object, descend, close, lift 0.10 m."),
    "get_obj_mass": ("get_obj_mass(name)", "mass in kg (grabs and lifts the block to weigh it)."),
    "say": ("say(text)", "report that the task cannot be done, and why."),
    "move_gripper_orientation": (
        "move_gripper_orientation(direction, distance)",
        "relative flange move: forward/backward/left/right/upward/downward by distance m.",
    ),
    "stack_object_on_object": (
        "stack_object_on_object(top, base)",
        "grab top, move 0.10 m (block) or 0.15 m (mug) above base, open.",
    ),
    "pick_and_place_next_to": (
        "pick_and_place_next_to(obj, ref, direction, distance)",
        "grab obj, move to ref + direction * distance + 0.10 m up, open.",
    ),
}
"""Signature and one-line doc of every built-in API."""

BUILTIN_API_NAMES: frozenset[str] = frozenset(API_DOCS)

ENCAPSULATED_API_NAMES: frozenset[str] = frozenset(
    {"move_gripper_orientation", "stack_object_on_object", "pick_and_place_next_to"}
)
"""LDIP's "learned" APIs: the simulator implements them, and a learned API of the same name
replaces the implementation (the learned code is what the supervisor verified)."""

API_PARAMS: dict[str, tuple[str, ...]] = {
    name: tuple(
        p.strip() for p in sig[sig.index("(") + 1 : sig.rindex(")")].split(",") if p.strip()
    )
    for name, (sig, _) in API_DOCS.items()
}
"""Parameter names of every built-in API (all required, positional or keyword)."""


Returns = Literal["none", "pose", "float"]

_NOT_NONE: dict[str, Returns] = {
    "get_current_pose": "pose",
    "get_obj_pose": "pose",
    "get_obj_mass": "float",
}
API_RETURNS: dict[str, Returns] = {name: _NOT_NONE.get(name, "none") for name in API_DOCS}
"""What each built-in API returns: nothing, a (position, quaternion) pair of float arrays, or a
float. The policy process rebuilds numpy values from the robot's reply with it."""


def builtin_api_defs() -> list[ApiDef]:
    """The built-in robot APIs as `ApiDef`s (for prompts and the library)."""
    from triplebus.schemas import ApiDef

    return [
        ApiDef(name=name, signature=sig, doc=doc, builtin=True)
        for name, (sig, doc) in API_DOCS.items()
    ]
