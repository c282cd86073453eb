"""Typed errors of the simulator service (all under `triplebus.runtime.TriplebusError`).

SimError
├── UnknownObjectError   an object name the scene does not have (lists the valid names)
├── ApiUsageError        wrong argument count/type/value for a robot API (shows the signature)
├── UnreachableError     a target pose the arm cannot reach
├── UnknownSceneError    a scene name without a scene file
└── SandboxError         the sandbox process could not be started or talked to
"""

from __future__ import annotations

from collections.abc import Iterable

from triplebus.runtime.errors import TriplebusError

__all__ = [
    "ApiUsageError",
    "SandboxError",
    "SimError",
    "UnknownObjectError",
    "UnknownSceneError",
    "UnreachableError",
]


class SimError(TriplebusError):
    """Base of the simulator's errors. `kind` is the short tag used in `ExecuteResult`."""

    kind = "sim"


class UnknownObjectError(SimError):
    """An object name is not in the scene."""

    kind = "unknown_object"

    def __init__(self, name: object, valid: Iterable[str]) -> None:
        self.name = name
        self.valid = sorted(valid)
        super().__init__(
            f"unknown object {name!r}; valid names are: {', '.join(self.valid)}. "
            "Use one of these names exactly."
        )


class ApiUsageError(SimError):
    """A robot API was called with the wrong number, type or value of arguments."""

    kind = "api_usage"

    def __init__(self, api: str, signature: str, problem: str) -> None:
        self.api, self.signature, self.problem = api, signature, problem
        super().__init__(f"{problem}; expected pri.{signature}")


class UnreachableError(SimError):
    """The arm cannot reach a target flange pose."""

    kind = "unreachable"

    def __init__(self, target: Iterable[float], residual: float, limit: float) -> None:
        self.target = tuple(float(v) for v in target)
        self.residual = residual
        shown = ", ".join(f"{v:.3f}" for v in self.target)
        if limit <= 0.0:
            why = f"it puts the grip point {residual:.3f} m deep into the table"
        else:
            why = f"the closest pose is {residual:.3f} m away (limit {limit:.3f} m)"
        super().__init__(
            f"target flange position ({shown}) (base frame) is unreachable: {why}. Choose a "
            "target within about 0.8 m of the robot base with the grip point (0.11 m below "
            "the flange) above the table."
        )


class UnknownSceneError(SimError):
    """There is no scene file of that name."""

    kind = "unknown_scene"

    def __init__(self, name: str, valid: Iterable[str]) -> None:
        self.name = name
        super().__init__(f"unknown scene {name!r}; available scenes: {', '.join(sorted(valid))}")


class SandboxError(SimError):
    """The sandbox process failed outside of the policy code (start-up, protocol)."""

    kind = "sandbox"
