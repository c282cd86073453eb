"""Wire message types of a Triple-S episode.

Every message is a frozen, keyword-only, tagged msgspec Struct carrying a common `Header`.
Wire types never forbid unknown fields, so an old reader decodes a message written by a newer
schema and skips what it does not know. Evolve a type only by adding fields with defaults.
"""

from __future__ import annotations

from typing import Any, Literal

import msgspec

__all__ = [
    "SCHEMA_VERSION",
    "ApiDef",
    "CameraFrame",
    "CameraInfo",
    "ChatMessage",
    "CritiqueRequest",
    "CritiqueResult",
    "Demonstration",
    "Drain",
    "EpisodeResult",
    "Event",
    "ExecuteRequest",
    "ExecuteResult",
    "Goal",
    "Header",
    "LLMExchange",
    "LLMUsage",
    "LibraryAppend",
    "LibraryUpdate",
    "LibraryVersion",
    "LibraryVersionRequest",
    "Message",
    "ModelConfig",
    "ModelInfo",
    "ModelInfoRequest",
    "ObjectObservation",
    "ObjectPose",
    "ObserveRequest",
    "PerceiveRequest",
    "RenderRequest",
    "ResetRequest",
    "RetrieveRequest",
    "RetrieveResult",
    "RoleConfig",
    "RoleConfigAck",
    "RpcError",
    "SceneObservation",
    "SimplifyRequest",
    "SimplifyResult",
    "SkillProposal",
    "SkillVerdict",
    "SolveRequest",
    "SolveResult",
    "Status",
    "SummarizeRequest",
    "TaskSubmission",
    "WorldState",
]

SCHEMA_VERSION = 1
"""Bumped when a message changes in a way old readers must know about (fields only ever added)."""


class Header(msgspec.Struct, frozen=True, kw_only=True, gc=False):
    """Common header of every message.

    Only strings and integers, so it can never be part of a reference cycle: `gc=False`
    keeps the garbage collector from tracking one more object per message.

    `msg_id` is `<sender>/<seq>`: unique per deployment without a uuid per message; a
    request's is `<sender>/<seq>.<16 hex digits>`, a suffix nobody else can predict (see
    `triplebus.runtime._bus.unguessable`), because the id names the reply it will accept.
    `parent_id` is the causal parent (for a reply: the request's `msg_id`).
    """

    msg_id: str
    episode_id: str = ""
    parent_id: str = ""
    sender: str
    sent_ns: int
    seq: int
    v: int = SCHEMA_VERSION


class Message(
    msgspec.Struct, frozen=True, kw_only=True, tag_field="type", tag=True, omit_defaults=True
):
    """Base of every wire message: tagged by class name in the `type` field.

    Fields equal to their defaults are left out of the JSON (smaller, faster messages); the
    header never is, so `v` always travels.
    """

    header: Header


# --- shared value types (not messages themselves) -------------------------------------------


class ObjectPose(msgspec.Struct, frozen=True, kw_only=True):
    """World position (m) and quaternion [w, x, y, z] of one object."""

    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)


class WorldState(msgspec.Struct, frozen=True, kw_only=True):
    """A simulator's state as LDIP scores it: flange position (base frame) and object poses."""

    gripper_pos: tuple[float, float, float]
    gripper_state: Literal["open", "close", "initial"] = "initial"
    objects: dict[str, ObjectPose] = {}


class Goal(msgspec.Struct, frozen=True, kw_only=True):
    """Final state a task is scored against (LDIP `goal_pos`): mugs are not scored."""

    gripper_pos: tuple[float, float, float]
    gripper_state: Literal["open", "close", "initial"]
    objects: dict[str, tuple[float, float, float]]


class ObjectObservation(msgspec.Struct, frozen=True, kw_only=True):
    """One object as the roles see it (from perception or simulator ground truth)."""

    name: str
    kind: Literal["block", "mug", "unknown"] = "block"
    color: str = ""
    shape: str = ""
    aliases: list[str] = []
    position: tuple[float, float, float]
    yaw: float = 0.0
    size: tuple[float, float, float] = (0.0, 0.0, 0.0)
    confidence: float = 1.0
    fixed: bool | None = None
    mass: float | None = None


class Demonstration(msgspec.Struct, frozen=True, kw_only=True):
    """A library demonstration: task description, thought and example code."""

    id: str
    task: str
    thought: str = ""
    code: str
    apis: list[str] = []
    source: str = "seed"


class ApiDef(msgspec.Struct, frozen=True, kw_only=True):
    """A robot API: built in (implemented by the simulator) or learned (Python source)."""

    name: str
    signature: str
    doc: str
    source: str = ""
    builtin: bool = True


class ChatMessage(msgspec.Struct, frozen=True, kw_only=True):
    role: Literal["system", "user", "assistant"]
    content: str


class ModelConfig(msgspec.Struct, frozen=True, kw_only=True):
    """Which LLM backend a role uses. Secrets (API keys) never travel on the bus."""

    backend: Literal["rules", "openai", "replay"] = "rules"
    model: str = "rules-v1"
    base_url: str = ""
    temperature: float = 0.0
    max_tokens: int = 1024
    timeout_s: float = 60.0
    retries: int = 2
    json_schema: bool = False
    replay_file: str = ""
    # How `json_schema = true` asks for structured output: OpenAI's `{"type": "json_schema",
    # "json_schema": {...}}`, or `{"type": "json_object", "schema": {...}}`, the form
    # llama.cpp's servers accept (they refuse the first with HTTP 500).
    json_format: Literal["json_schema", "json_object"] = "json_schema"
    # The instance of a `triplebus-llm` model service to use: its endpoint and model name
    # are asked over the bus (`ModelInfoRequest`) and replace `base_url` and `model`.
    service: str = ""
    # The model's context window in tokens (0 = unknown: prompts are sent as they are). A
    # model service fills it in; a role then trims its prompt to fit (the solver drops the
    # least similar demonstrations first) instead of having the server refuse the call.
    context_tokens: int = 0
    # Where the answer ends: the server stops generating at any of these strings.
    stop: list[str] = []


class LLMUsage(msgspec.Struct, frozen=True, kw_only=True):
    """What model calls cost: how many, their wall time (as the role's LLM client measured it
    around each call) and the tokens in and out the backend reported (0 when it reports none).

    A role result carries the usage of the calls made for that request (the solver may call
    its model more than once); `EpisodeResult.llm_usage` sums them per stage. `a + b` adds two.
    """

    calls: int = 0
    latency_s: float = 0.0
    prompt_tokens: int = 0
    completion_tokens: int = 0

    def __add__(self, other: LLMUsage) -> LLMUsage:
        return LLMUsage(
            calls=self.calls + other.calls,
            latency_s=self.latency_s + other.latency_s,
            prompt_tokens=self.prompt_tokens + other.prompt_tokens,
            completion_tokens=self.completion_tokens + other.completion_tokens,
        )


class CameraInfo(msgspec.Struct, frozen=True, kw_only=True):
    """Pinhole intrinsics and the camera-to-world transform (row-major 4x4)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    world_from_camera: list[float]
    near: float = 0.01
    far: float = 5.0


# --- episode -------------------------------------------------------------------------------


class TaskSubmission(Message, frozen=True, kw_only=True):
    """A user's instruction, submitted to the supervisor."""

    task_id: str
    instruction: str
    scene: str = "observable"
    goal: Goal | None = None
    method: str = "triple-s"
    perception: bool = False
    learn: bool = True
    suite: str = ""  # unused: nothing sets or reads it (kept so every submission decodes)
    timeout_s: float = 120.0
    layout_seed: int | None = None


class EpisodeResult(Message, frozen=True, kw_only=True):
    """The supervisor's verdict on one episode."""

    task_id: str
    instruction: str
    outcome: Literal["success", "failure", "executed", "cannot", "error", "timeout"]
    score: float | None = None
    score_l2: float | None = None
    tasks: list[str] = []
    unresolved: list[str] = []  # what the simplifier could not map to the scene
    code: str = ""
    attempts: int = 0
    executed_ok: bool = False
    error: str = ""
    final_state: WorldState | None = None
    stage_latency_s: dict[str, float] = {}
    # The model calls' time, summed over the role results of the episode (`llm_usage`); part
    # of the stages' time above, which also holds the bus, the parsing and the queueing.
    llm_latency_s: float = 0.0
    library_version: int = 0
    learned: list[str] = []
    models: dict[str, str] = {}
    # Model calls per stage ("simplify", "solve", "summarize", "verify"), from the role
    # results; a stage whose role did not answer (timeout, error) is missing or undercounted.
    llm_usage: dict[str, LLMUsage] = {}


class SceneObservation(Message, frozen=True, kw_only=True):
    """The scene description the roles read."""

    scene: str
    source: Literal["ground_truth", "perception"] = "ground_truth"
    objects: list[ObjectObservation] = []
    gripper_pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gripper_state: str = "initial"
    frame_id: str = ""
    confidence: float = 1.0
    notes: list[str] = []


class CameraFrame(Message, frozen=True, kw_only=True):
    """An RGB-D frame. `rgb` is packed rgb8 rows, `depth` float32 metres (both base64 in JSON)."""

    frame_id: str
    stamp_ns: int
    camera: CameraInfo
    rgb: bytes
    depth: bytes = b""


class SimplifyRequest(Message, frozen=True, kw_only=True):
    instruction: str
    scene: SceneObservation


class SimplifyResult(Message, frozen=True, kw_only=True):
    """Explicit minimal tasks; parts that could not be resolved are kept verbatim."""

    tasks: list[str]
    unresolved: list[str] = []
    cannot: str = ""
    model: str = ""
    llm_usage: LLMUsage | None = None  # the model calls behind this answer


class RetrieveRequest(Message, frozen=True, kw_only=True):
    queries: list[str]
    k: int = 3


class RetrieveResult(Message, frozen=True, kw_only=True):
    demos: list[Demonstration]
    scores: list[float] = []
    apis: list[ApiDef] = []  # the learned APIs (the built-in ones are in triplebus.policy.api)
    library_version: int = 0


class SolveRequest(Message, frozen=True, kw_only=True):
    """Everything the solver needs; `feedback` carries the previous attempt's code and error.

    `unresolved` are phrases of the instruction the simplifier could not map to any scene
    object, and `cannot` its reason why the request (or part of it) cannot be done; the
    solver's prompt shows both, so the code can report them with `pri.say` instead of guessing.
    """

    instruction: str
    tasks: list[str]
    scene: SceneObservation
    demos: list[Demonstration] = []
    apis: list[ApiDef] = []
    attempt: int = 1
    previous_code: str = ""
    feedback: str = ""
    prompt_version: str = ""  # "" = the solver's configured prompt version
    unresolved: list[str] = []
    cannot: str = ""


class SolveResult(Message, frozen=True, kw_only=True):
    code: str
    thought: str = ""
    cannot: str = ""
    model: str = ""
    llm_usage: LLMUsage | None = None  # every model call behind this answer (re-generations too)


class ExecuteRequest(Message, frozen=True, kw_only=True):
    """Run policy code in the sandbox. `apis` are learned APIs loaded into the namespace."""

    code: str
    scene: str = "observable"
    reset: bool = True
    apis: list[ApiDef] = []
    layout_seed: int | None = None
    timeout_s: float = 60.0
    dry_run: bool = False


class ExecuteResult(Message, frozen=True, kw_only=True):
    ok: bool
    error_kind: str = ""
    error_message: str = ""
    error_line: int | None = None
    final_state: WorldState | None = None
    api_calls: list[str] = []
    said: list[str] = []
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    worker: str = ""
    # What isolated the program's process, e.g. "namespaces (...), seccomp (...)"; a reply
    # from a worker started with `unsafe_no_isolation` says "UNSAFE ...".
    isolation: str = ""


class ResetRequest(Message, frozen=True, kw_only=True):
    scene: str = "observable"
    layout_seed: int | None = None


class ObserveRequest(Message, frozen=True, kw_only=True):
    """Ask the sim for its ground-truth scene observation, without a reset. No episode sends
    it (an episode observes with `ResetRequest`, which resets first); tools may."""

    scene: str = "observable"


class RenderRequest(Message, frozen=True, kw_only=True):
    """Ask the sim for an RGB-D frame: of a freshly reset `scene` (with `layout_seed`) when
    one is named, else of the worker's current scene."""

    width: int = 640
    height: int = 480
    scene: str = ""
    layout_seed: int | None = None


class PerceiveRequest(Message, frozen=True, kw_only=True):
    """Perceive a scene. Without `frame`, perception asks a sim worker itself for a frame of
    `scene` freshly reset with `layout_seed` (a `RenderRequest` bounded by `render_timeout_s`),
    so the frame crosses the bus once. A request carrying a `frame` (the older shape, and what
    a caller with a frame of its own sends) is perceived as it is."""

    frame: CameraFrame | None = None
    scene: str = "observable"
    layout_seed: int | None = None
    render_timeout_s: float = 30.0


class SummarizeRequest(Message, frozen=True, kw_only=True):
    instruction: str
    tasks: list[str]
    code: str
    apis: list[ApiDef] = []


class SkillProposal(Message, frozen=True, kw_only=True):
    """A new higher-level API built only from existing APIs, and a demonstration using it."""

    api: ApiDef | None = None
    demo: Demonstration | None = None
    reason: str = ""
    model: str = ""
    llm_usage: LLMUsage | None = None


class CritiqueRequest(Message, frozen=True, kw_only=True):
    proposal: SkillProposal
    original_code: str


class CritiqueResult(Message, frozen=True, kw_only=True):
    accept: bool
    reason: str = ""
    llm_usage: LLMUsage | None = None


class SkillVerdict(Message, frozen=True, kw_only=True):
    """The supervisor's verification of a skill proposal."""

    proposal_id: str
    accepted: bool
    checks: dict[str, bool] = {}
    reasons: list[str] = []


class LibraryAppend(Message, frozen=True, kw_only=True):
    """Append a verified API and demonstration; delete demos more similar than the threshold."""

    api: ApiDef | None = None
    demo: Demonstration | None = None
    delete_similar: bool = True


class LibraryUpdate(Message, frozen=True, kw_only=True):
    version: int
    added: list[str] = []
    deleted: list[str] = []


class LibraryVersionRequest(Message, frozen=True, kw_only=True):
    pass


class LibraryVersion(Message, frozen=True, kw_only=True):
    version: int
    n_demos: int
    n_apis: int
    apis: list[str] = []


# --- control, telemetry, errors ------------------------------------------------------------


class RoleConfig(Message, frozen=True, kw_only=True):
    """Switch a role's model. Empty `instance` targets every instance of the role."""

    role: str
    instance: str = ""
    model: ModelConfig


class Drain(Message, frozen=True, kw_only=True):
    """Ask an instance to stop taking new requests (finish in-flight ones, then leave)."""

    role: str
    instance: str


class RoleConfigAck(Message, frozen=True, kw_only=True):
    """An instance's answer to a `RoleConfig`: the swap done, or (`error` set) refused, in
    which case `current` is the model it keeps."""

    role: str
    instance: str
    previous: ModelConfig
    current: ModelConfig
    in_flight_on_previous: int = 0
    error: str = ""


class LLMExchange(Message, frozen=True, kw_only=True):
    """One LLM call with the exact rendered prompt, so a log can replay it without a model."""

    role: str
    backend: str
    model: str
    messages: list[ChatMessage]
    params: dict[str, Any] = {}
    response: str = ""
    error: str = ""
    latency_s: float = 0.0
    prompt_tokens: int = 0
    completion_tokens: int = 0
    prompt_version: str = ""


class ModelInfoRequest(Message, frozen=True, kw_only=True):
    """Ask a model service (`triplebus-llm`) what it serves and where."""


class ModelInfo(Message, frozen=True, kw_only=True):
    """What a model service serves: its OpenAI-compatible endpoint and the model's name there."""

    instance: str
    model: str
    base_url: str
    model_file: str = ""
    size_bytes: int = 0
    architecture: str = ""
    n_ctx: int = 0
    engine: str = ""


class Event(Message, frozen=True, kw_only=True):
    """Something worth knowing: a dropped malformed payload, a dead peer, a retry, a failure."""

    level: Literal["debug", "info", "warning", "error"] = "info"
    kind: str
    message: str
    detail: dict[str, Any] = {}


class RpcError(Message, frozen=True, kw_only=True):
    """Typed error reply to a request (its `header.parent_id` is the request id)."""

    error_kind: str
    message: str
    retryable: bool = False
    # The model calls a role made before it gave up (a solver whose every answer was cut
    # off): they cost the episode their time as much as the calls of a result do.
    llm_usage: LLMUsage | None = None


class Status(Message, frozen=True, kw_only=True):
    """Periodic heartbeat of a node."""

    role: str
    instance: str
    state: Literal["starting", "ready", "draining", "stopping"] = "ready"
    in_flight: int = 0
    handled: int = 0
    dropped: int = 0
    model: str = ""
    # Other nodes this one sees through liveliness. Among peers that is exactly the nodes it
    # has a direct link to, i.e. whose traffic reaches it (peers do not route for each other).
    seen: int = 0
