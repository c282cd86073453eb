"""Typed errors of the perception service (all under `triplebus.runtime.TriplebusError`).

PerceptionError
├── FrameError        a camera frame that cannot be interpreted (wrong size, missing depth,
│                     impossible intrinsics): names the field, what was expected, what arrived
└── RenderError       the sim worker asked for a frame answered something else
"""

from __future__ import annotations

from triplebus.runtime.errors import TriplebusError

__all__ = ["FrameError", "PerceptionError", "RenderError"]


class PerceptionError(TriplebusError):
    """Base of the perception service's errors."""


class FrameError(PerceptionError):
    """A camera frame is structurally unusable.

    Args:
        field: the offending field (`rgb`, `depth`, `camera.fx`, ...).
        expected: what a valid frame holds there.
        got: what arrived.
    """

    def __init__(self, field: str, expected: str, got: str) -> None:
        super().__init__(
            f"camera frame field {field!r}: expected {expected}, got {got}; "
            "re-render the frame (RenderRequest) or check the sender's camera settings"
        )
        self.field, self.expected, self.got = field, expected, got


class RenderError(PerceptionError):
    """The sim worker asked for a frame answered with another message than a `CameraFrame`.

    Args:
        instance: the worker that answered (its `header.sender`).
        got: the type of its answer.
    """

    def __init__(self, instance: str, got: str) -> None:
        super().__init__(
            f"the sim worker {instance!r} answered a RenderRequest with {got}, expected a "
            "CameraFrame; is it a sim of another version? Check `triplebus peers`"
        )
        self.instance, self.got = instance, got
