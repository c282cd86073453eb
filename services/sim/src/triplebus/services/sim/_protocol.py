"""Messages between the executor (parent) and its sim worker process, one JSON line each."""

from __future__ import annotations

import msgspec
from triplebus.schemas import CameraInfo, ObjectObservation, WorldState

__all__ = [
    "ErrorReply",
    "ExecJob",
    "ExecReply",
    "Job",
    "NativeJob",
    "ObserveJob",
    "ObserveReply",
    "RenderJob",
    "RenderReply",
    "Reply",
    "ResetJob",
    "StateReply",
]


class ExecJob(msgspec.Struct, frozen=True, tag="exec"):
    code: str
    scene: str
    reset: bool
    apis: list[tuple[str, str]]
    layout_seed: int | None
    timeout_s: float


class NativeJob(msgspec.Struct, frozen=True, tag="native"):
    """Test-only: run Python with full builtins in a policy process (no language layer)."""

    code: str
    timeout_s: float


class ResetJob(msgspec.Struct, frozen=True, tag="reset"):
    scene: str
    layout_seed: int | None


class ObserveJob(msgspec.Struct, frozen=True, tag="observe"):
    scene: str


class RenderJob(msgspec.Struct, frozen=True, tag="render"):
    width: int
    height: int


Job = ExecJob | NativeJob | ResetJob | ObserveJob | RenderJob


class ExecReply(msgspec.Struct, frozen=True, tag="exec_reply"):
    ok: bool
    error_kind: str = ""
    error_message: str = ""
    error_line: int | None = None
    final_state: WorldState | None = None
    api_calls: list[str] = []
    said: list[str] = []
    printed: str = ""
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    isolation: str = ""
    exit_status: int | None = None


class StateReply(msgspec.Struct, frozen=True, tag="state_reply"):
    scene: str
    state: WorldState


class ObserveReply(msgspec.Struct, frozen=True, tag="observe_reply"):
    scene: str
    objects: list[ObjectObservation]
    state: WorldState


class RenderReply(msgspec.Struct, frozen=True, tag="render_reply"):
    rgb: bytes
    depth: bytes
    camera: CameraInfo


class ErrorReply(msgspec.Struct, frozen=True, tag="error_reply"):
    kind: str
    message: str


Reply = ExecReply | StateReply | ObserveReply | RenderReply | ErrorReply
