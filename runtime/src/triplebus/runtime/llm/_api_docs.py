"""The built-in robot API (LDIP's `pri` object) as `ApiDef`s: what the solver prompt lists.

`BUILTIN_APIS` are the primitives the simulator implements. `ENCAPSULATED_APIS` are the three
higher-level calls LDIP's original system shipped ready-made; in triplebus the Summary stage
is meant to learn such APIs, so they are not listed by default (the simulator still accepts
them, so a baseline may list them with `builtin_apis(include_encapsulated=True)`).
Signatures are written without the `pri.` prefix; prompts add it for built-ins.
"""

from __future__ import annotations

from triplebus.schemas import ApiDef

__all__ = ["BUILTIN_APIS", "ENCAPSULATED_APIS", "builtin_apis"]

BUILTIN_APIS: tuple[ApiDef, ...] = (
    ApiDef(
        name="gripper_ctrl",
        signature="gripper_ctrl(state: str) -> None",
        doc="Open ('open') or close ('close') the fingers, then hold for about a second; the "
        "arm stays where it is.",
    ),
    ApiDef(
        name="move",
        signature="move(position: np.ndarray, quaternion: np.ndarray) -> None",
        doc="Move the gripper to `position` [x, y, z] (m, robot frame) with orientation "
        "`quaternion` [w, x, y, z]. Both arguments are required; to keep the current "
        "orientation pass the quaternion from get_current_pose().",
    ),
    ApiDef(
        name="get_current_pose",
        signature="get_current_pose() -> tuple[np.ndarray, np.ndarray]",
        doc="The gripper's current (position, quaternion) in the robot frame.",
    ),
    ApiDef(
        name="get_obj_pose",
        signature="get_obj_pose(name: str) -> tuple[np.ndarray, np.ndarray]",
        doc="(position, quaternion) of the object `name`, where position is the gripper target "
        "that grasps the object at its centre; add offsets to it to move relative to the "
        "object. An unknown name raises an error listing the valid names.",
    ),
    ApiDef(
        name="reset_robot",
        signature="reset_robot() -> None",
        doc="Move the gripper back to its home pose about 0.22 m above the table; the fingers "
        "stay as they are.",
    ),
    ApiDef(
        name="grab",
        signature="grab(name: str) -> None",
        doc="Pick up the object `name`: open, go 0.10 m above it, descend, close, and lift "
        "0.10 m. The object is then held until the gripper opens.",
    ),
    ApiDef(
        name="get_obj_mass",
        signature="get_obj_mass(name: str) -> float",
        doc="Mass of the object `name` in kg, measured by briefly lifting it; afterwards the "
        "fingers are released and the object may have shifted slightly.",
    ),
    ApiDef(
        name="say",
        signature="say(text: str) -> None",
        doc="Tell the person something, e.g. why the request cannot be carried out.",
    ),
)

ENCAPSULATED_APIS: tuple[ApiDef, ...] = (
    ApiDef(
        name="move_gripper_orientation",
        signature="move_gripper_orientation(direction: str, distance: float) -> None",
        doc="Move the gripper `distance` m from where it is, keeping its orientation; "
        "`direction` is one of forward, backward, left, right, upward, downward.",
    ),
    ApiDef(
        name="stack_object_on_object",
        signature="stack_object_on_object(top: str, base: str) -> None",
        doc="Pick up `top` and drop it onto `base`: released 0.10 m above a block or 0.15 m "
        "above a mug, with the base's orientation.",
    ),
    ApiDef(
        name="pick_and_place_next_to",
        signature="pick_and_place_next_to(obj: str, ref: str, direction: str, distance: float)"
        " -> None",
        doc="Pick up `obj` and drop it `distance` m from `ref` in `direction` (forward, "
        "backward, left, right), released 0.10 m above the table position.",
    ),
)


def builtin_apis(*, include_encapsulated: bool = False) -> list[ApiDef]:
    """The built-in APIs a prompt lists, optionally with LDIP's three encapsulated ones."""
    return [*BUILTIN_APIS, *(ENCAPSULATED_APIS if include_encapsulated else ())]
