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
    "API_TABLE",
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

API_TABLE: dict[str, tuple[str, str]] = {
    "gripper_ctrl": (
        "gripper_ctrl(state: str) -> None",
        "Open ('open') or close ('close') the fingers, then hold for about a second; the "
        "arm stays where it is.",
    ),
    "move": (
        "move(position: np.ndarray, quaternion: np.ndarray) -> None",
        "Move the gripper to `position` [x, y, z] (m, robot frame) with orientation "
        "`quaternion` [w, x, y, z]. Both arguments are required; to keep the current "
        "orientation pass the quaternion from get_current_pose().",
    ),
    "get_current_pose": (
        "get_current_pose() -> tuple[np.ndarray, np.ndarray]",
        "The gripper's current (position, quaternion) in the robot frame.",
    ),
    "get_obj_pose": (
        "get_obj_pose(name: str) -> tuple[np.ndarray, np.ndarray]",
        "(position, quaternion) of the object `name`, where position is the gripper target "
        "that grasps the object at its centre; add offsets to it to move relative to the "
        "object. An unknown name raises an error listing the valid names.",
    ),
    "reset_robot": (
        "reset_robot() -> None",
        "Move the gripper back to its home pose about 0.22 m above the table; the fingers "
        "stay as they are.",
    ),
    "grab": (
        "grab(name: str) -> None",
        "Pick up the object `name`: open, go 0.10 m above it, descend, close, and lift "
        "0.10 m. The object is then held until the gripper opens.",
    ),
    "get_obj_mass": (
        "get_obj_mass(name: str) -> float",
        "Mass of the object `name` in kg, measured by briefly lifting it; afterwards the "
        "fingers are released and the object may have shifted slightly.",
    ),
    "say": (
        "say(text: str) -> None",
        "Tell the person something, e.g. why the request cannot be carried out.",
    ),
    "move_gripper_orientation": (
        "move_gripper_orientation(direction: str, distance: float) -> None",
        "Move the gripper `distance` m from where it is, keeping its orientation; "
        "`direction` is one of forward, backward, left, right, upward, downward.",
    ),
    "stack_object_on_object": (
        "stack_object_on_object(top: str, base: str) -> None",
        "Pick up `top` and drop it onto `base`: released 0.10 m above a block or 0.15 m "
        "above a mug, with the base's orientation.",
    ),
    "pick_and_place_next_to": (
        "pick_and_place_next_to(obj: str, ref: str, direction: str, distance: float) -> None",
        "Pick up `obj` and drop it `distance` m from `ref` in `direction` (forward, "
        "backward, left, right), released 0.10 m above the table position.",
    ),
}
"""Every built-in API: its typed signature (without `pri.`) and its doc, as the prompts show
them (their bytes are pinned by the recorded logs the replay backend answers from)."""


def _params(signature: str) -> tuple[str, ...]:
    inner = signature[signature.index("(") + 1 : signature.index(")")]
    return tuple(p.split(":")[0].strip() for p in inner.split(",") if p.strip())


API_PARAMS: dict[str, tuple[str, ...]] = {n: _params(sig) for n, (sig, _) in API_TABLE.items()}
"""Parameter names of every built-in API (all required, positional or keyword)."""

API_DOCS: dict[str, tuple[str, str]] = {
    n: (f"{n}({', '.join(API_PARAMS[n])})", doc) for n, (_, doc) in API_TABLE.items()
}
"""Short signature (as error messages show it) and doc of every built-in API."""

BUILTIN_API_NAMES: frozenset[str] = frozenset(API_DOCS)

ENCAPSULATED_API_NAMES: frozenset[str] = frozenset(
    {"move_gripper_orientation", "stack_object_on_object", "pick_and_place_next_to"}
)
"""LDIP's "learned" APIs: the simulator implements them, and a learned API of the same name
replaces the implementation (the learned code is what the supervisor verified)."""

Returns = Literal["none", "pose", "float"]

_NOT_NONE: dict[str, Returns] = {
    "get_current_pose": "pose",
    "get_obj_pose": "pose",
    "get_obj_mass": "float",
}
API_RETURNS: dict[str, Returns] = {name: _NOT_NONE.get(name, "none") for name in API_DOCS}
"""What each built-in API returns: nothing, a (position, quaternion) pair of float arrays, or a
float. The policy process rebuilds numpy values from the robot's reply with it."""


def builtin_api_defs(*, include_encapsulated: bool = True) -> list[ApiDef]:
    """The built-in robot APIs as `ApiDef`s (prompts, the library's table)."""
    from triplebus.schemas import ApiDef

    return [
        ApiDef(name=name, signature=sig, doc=doc, builtin=True)
        for name, (sig, doc) in API_TABLE.items()
        if include_encapsulated or name not in ENCAPSULATED_API_NAMES
    ]
