"""The `pri` robot API of LDIP, on top of a `SimWorld`.

Every public method validates its arguments (count, type, value) and raises `ApiUsageError`
showing the signature, resolves shape aliases, and logs the call. Positions and quaternions
are returned as numpy arrays, as the reference code expects (`pos + np.array([...])`).
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
import numpy.typing as npt
from triplebus.policy.api import API_DOCS, DIRECTIONS, OBJ_POSE_Z_OFFSET
from triplebus.services.sim._errors import ApiUsageError

if TYPE_CHECKING:
    from triplebus.services.sim._world import SimWorld

__all__ = ["RobotAPI"]

FloatArray = npt.NDArray[np.float64]

_MAX_ENTRY = 200
"""Characters of one `calls` entry (5,000 entries at most: about 1 MB in all)."""


_F = TypeVar("_F", bound=Callable[..., Any])


def _api(fn: _F) -> _F:
    """Bind the call to the method's signature first, so misuse names the signature."""
    sig = inspect.signature(fn)
    name = fn.__name__
    shown = API_DOCS[name][0]

    def wrapper(self: RobotAPI, *args: Any, **kwargs: Any) -> Any:
        try:
            sig.bind(self, *args, **kwargs)
        except TypeError as exc:
            raise ApiUsageError(name, shown, f"pri.{name}: {exc}") from None
        self._log(name, args, kwargs)
        return fn(self, *args, **kwargs)

    wrapper.__name__ = name
    wrapper.__doc__ = fn.__doc__
    wrapper.__signature__ = sig  # type: ignore[attr-defined]
    return wrapper  # type: ignore[return-value]


def _fmt(v: Any) -> str:
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if isinstance(v, float | np.floating):
        return f"{float(v):.4g}"
    return repr(v)


class RobotAPI:
    """The robot API the sim worker serves: each `pri.<api>(...)` a policy process sends
    becomes a call of the method of that name (its arguments as they crossed the pipe).

    Args:
        world: the simulated world it drives.
        max_said: cap on stored `say` texts (and their length), against output floods.
    """

    def __init__(self, world: SimWorld, *, max_said: int = 100, max_calls: int = 5000) -> None:
        self._world = world
        self.calls: list[str] = []
        self.said: list[str] = []
        self._max_said = max_said
        self._max_calls = max_calls

    def log_call(self, name: str, args: Sequence[Any], kwargs: dict[str, Any]) -> None:
        """Record a call in `calls` (learned APIs, which run in the policy process, report
        theirs through this)."""
        self._log(name, tuple(args), kwargs)

    def _log(self, name: str, args: tuple[Any, ...], kwargs: dict[str, Any]) -> None:
        if len(self.calls) >= self._max_calls:
            return
        try:
            parts = [_fmt(a) for a in args] + [f"{k}={_fmt(v)}" for k, v in kwargs.items()]
        except RecursionError:  # arguments nested past any use: the call is logged unread
            parts = ["..."]
        entry = f"{name}({', '.join(parts)})"
        if len(entry) > _MAX_ENTRY:  # the log goes back in the reply: bounded per entry
            entry = entry[: _MAX_ENTRY - 4] + "...)"
        self.calls.append(entry)

    # --- argument helpers ----------------------------------------------------------------

    @staticmethod
    def _vector(api: str, arg: str, value: Any, n: int) -> FloatArray:
        shown = API_DOCS[api][0]
        try:
            arr = np.asarray(value, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise ApiUsageError(
                api, shown, f"pri.{api}: {arg} must be {n} numbers, got {value!r}"
            ) from None
        if arr.shape != (n,) or not np.all(np.isfinite(arr)):
            raise ApiUsageError(
                api, shown, f"pri.{api}: {arg} must be {n} finite numbers, got {_fmt(value)}"
            )
        return arr

    def _name(self, api: str, value: Any) -> str:
        if not isinstance(value, str):
            raise ApiUsageError(
                api, API_DOCS[api][0], f"pri.{api}: object name must be a str, got {value!r}"
            )
        return self._world.spec.resolve(value).name

    @staticmethod
    def _distance(api: str, value: Any) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float | np.number):
            raise ApiUsageError(
                api, API_DOCS[api][0], f"pri.{api}: distance must be a number, got {value!r}"
            )
        d = float(value)
        if not math.isfinite(d):
            raise ApiUsageError(api, API_DOCS[api][0], f"pri.{api}: distance must be finite")
        return d

    @staticmethod
    def _direction(api: str, value: Any) -> FloatArray:
        if isinstance(value, str):
            key = value.strip().lower()
            if key not in DIRECTIONS:
                raise ApiUsageError(
                    api, API_DOCS[api][0],
                    f"pri.{api}: unknown direction {value!r}; use one of "
                    + ", ".join(sorted(DIRECTIONS)),
                )  # fmt: skip
            return np.array(DIRECTIONS[key])
        return RobotAPI._vector(api, "direction", value, 3)

    # --- the API -------------------------------------------------------------------------

    @_api
    def gripper_ctrl(self, state: str) -> None:
        """Open or close the gripper, then hold ~1 s (sim time)."""
        if state not in ("open", "close"):
            raise ApiUsageError(
                "gripper_ctrl", API_DOCS["gripper_ctrl"][0],
                f"pri.gripper_ctrl: state must be 'open' or 'close', got {state!r}",
            )  # fmt: skip
        self._world.set_gripper(state)

    @_api
    def move(self, position: Any, quaternion: Any) -> None:
        """Move the flange to a base-frame pose."""
        pos = self._vector("move", "position", position, 3)
        quat = self._vector("move", "quaternion", quaternion, 4)
        norm = float(np.linalg.norm(quat))
        if norm < 1e-6:
            raise ApiUsageError("move", API_DOCS["move"][0], "pri.move: quaternion has norm 0")
        self._world.move_flange(pos, quat / norm)

    @_api
    def get_current_pose(self) -> tuple[FloatArray, FloatArray]:
        """Flange position (base frame) and quaternion [w, x, y, z]."""
        return self._world.flange_pose()

    @_api
    def get_obj_pose(self, name: str) -> tuple[FloatArray, FloatArray]:
        """World x, y, z - 0.31 and yaw quaternion [w, x, y, z] of an object."""
        return self._obj_pose(self._name("get_obj_pose", name))

    def _obj_pose(self, canonical: str) -> tuple[FloatArray, FloatArray]:
        pos, yaw = self._world.object_world_pose(canonical)
        pos[2] -= OBJ_POSE_Z_OFFSET
        return pos, np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])

    @_api
    def reset_robot(self) -> None:
        """Move the flange to the home pose (gripper unchanged)."""
        self._world.move_flange(np.array(self._world.spec.home_flange), np.array([1.0, 0, 0, 0]))

    def _grab(self, canonical: str) -> None:
        pos, quat = self._obj_pose(canonical)
        above = pos + np.array([0.0, 0.0, 0.10])
        self._world.check_reachable(above, quat)  # refuse before any motion
        self._world.set_gripper("open")
        self._world.move_flange(above, quat)
        self._world.move_flange(pos, quat)
        self._world.set_gripper("close")
        self._world.move_flange(above, quat)

    @_api
    def grab(self, name: str) -> None:
        """Open, move 0.10 m above the object, descend, close, lift 0.10 m."""
        self._grab(self._name("grab", name))

    @_api
    def get_obj_mass(self, name: str) -> float:
        """Mass of a block in kg: grabs and lifts it, puts it back, gripper state "initial"."""
        canonical = self._name("get_obj_mass", name)
        spec = self._world.spec.resolve(canonical)
        pos, quat = self._obj_pose(canonical)
        self._grab(canonical)
        self._world.move_flange(pos + np.array([0.0, 0.0, 0.002]), quat)
        self._world.set_gripper("open")
        self._world.move_flange(pos + np.array([0.0, 0.0, 0.10]), quat)
        self._world.gripper_state = "initial"
        return spec.mass

    @_api
    def say(self, text: Any) -> None:
        """Report that the task cannot be done."""
        if len(self.said) < self._max_said:
            self.said.append(str(text)[:2000])

    @_api
    def move_gripper_orientation(self, direction: str, distance: float) -> None:
        """Move the flange relative to its current position along a named direction."""
        d = self._direction("move_gripper_orientation", direction)
        dist = self._distance("move_gripper_orientation", distance)
        pos, quat = self._world.flange_pose()
        self._world.move_flange(pos + d * dist, quat)

    @_api
    def stack_object_on_object(self, top: str, base: str) -> None:
        """Grab `top`, move above `base` (0.10 m block / 0.15 m mug), open."""
        t = self._name("stack_object_on_object", top)
        b = self._name("stack_object_on_object", base)
        if t == b:
            raise ApiUsageError(
                "stack_object_on_object", API_DOCS["stack_object_on_object"][0],
                f"pri.stack_object_on_object: cannot stack {t!r} on itself",
            )  # fmt: skip
        self._grab(t)
        bpos, bquat = self._obj_pose(b)
        lift = 0.15 if self._world.spec.resolve(b).kind == "mug" else 0.10
        self._world.move_flange(bpos + np.array([0.0, 0.0, lift]), bquat)
        self._world.set_gripper("open")

    @_api
    def pick_and_place_next_to(self, obj: str, ref: str, direction: Any, distance: float) -> None:
        """Grab `obj`, move to `ref` + direction * distance + 0.10 m up, open."""
        o = self._name("pick_and_place_next_to", obj)
        r = self._name("pick_and_place_next_to", ref)
        d = self._direction("pick_and_place_next_to", direction)
        dist = self._distance("pick_and_place_next_to", distance)
        self._grab(o)
        rpos, rquat = self._obj_pose(r)
        self._world.move_flange(rpos + d * dist + np.array([0.0, 0.0, 0.10]), rquat)
        self._world.set_gripper("open")


for _name in API_DOCS:
    # An API must be a method of RobotAPI; this catches a doc entry without implementation.
    assert callable(getattr(RobotAPI, _name)), _name
