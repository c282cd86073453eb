"""Prompts: versioned templates, rendering from typed requests, output schemas and parsers.

Templates live in `prompts/<role>.<version>.md` (package data). A template is Markdown split
into chat messages by `<!-- role: system|user|assistant -->` marker lines; text before the
first marker is a header comment. `{{name}}` placeholders are filled in one pass from the
typed request (a value containing `{{...}}` is never expanded again).

Rendering is deterministic (positions rounded, fixed ordering), because the replay backend
matches prompts byte for byte. The parsers here are what the roles use for every backend, so
a rules or replay answer is held to the same format as a model's.
"""

from __future__ import annotations

import copy
import functools
import hashlib
import json
import keyword
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import msgspec
from triplebus.runtime.llm._api_docs import BUILTIN_APIS
from triplebus.runtime.llm._errors import LLMConfigError, LLMMalformedResponse
from triplebus.runtime.llm._types import LLMCall
from triplebus.schemas import (
    ApiDef,
    ChatMessage,
    CritiqueRequest,
    Demonstration,
    Message,
    SceneObservation,
    SimplifyRequest,
    SkillProposal,
    SolveRequest,
    SummarizeRequest,
)

__all__ = [
    "ROLES",
    "CriticAnswer",
    "SimplifierAnswer",
    "SolverAnswer",
    "SummarizerAnswer",
    "build_call",
    "parse_critic",
    "parse_simplifier",
    "parse_solver",
    "parse_summarizer",
    "prompt_version",
    "render_apis",
    "render_prompt",
    "render_scene",
    "response_schema",
    "role_for_request",
]

Role = Literal["simplifier", "solver", "summarizer", "critic"]

ROLES: tuple[str, ...] = ("simplifier", "solver", "summarizer", "critic")
"""The roles that have prompts."""

_REQUEST_TYPES: dict[str, type[Message]] = {
    "simplifier": SimplifyRequest,
    "solver": SolveRequest,
    "summarizer": SummarizeRequest,
    "critic": CritiqueRequest,
}

_FIELDS: dict[str, frozenset[str]] = {
    "simplifier": frozenset({"scene", "instruction"}),
    "solver": frozenset({"scene", "apis", "demos", "instruction", "tasks", "feedback"}),
    "summarizer": frozenset({"apis", "instruction", "tasks", "code"}),
    "critic": frozenset({"apis", "proposal", "original_code"}),
}

_MARKER = re.compile(r"^<!--\s*role:\s*(system|user|assistant)\s*-->[ \t]*$", re.M)
_PLACEHOLDER = re.compile(r"\{\{\s*([a-z_]+)\s*\}\}")


# --- templates -------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Template:
    role: str
    version: str
    parts: tuple[tuple[Literal["system", "user", "assistant"], str], ...]
    digest: str


def _check_role(role: str) -> None:
    if role not in _FIELDS:
        raise LLMConfigError(
            f"no prompts for role {role!r}",
            expected=f"one of {list(ROLES)}",
            got=repr(role),
            hint="Use a role name exactly as listed.",
        )


@functools.lru_cache(maxsize=64)
def _load(role: str, version: str, prompt_dir: str | None) -> _Template:
    _check_role(role)
    fname = f"{role}.{version}.md"
    try:
        if prompt_dir is None:
            text = (resources.files("triplebus.runtime.llm") / "prompts" / fname).read_text(
                encoding="utf-8"
            )
        else:
            text = (Path(prompt_dir) / fname).read_text(encoding="utf-8")
    except (OSError, ModuleNotFoundError) as e:
        where = prompt_dir or "the triplebus.runtime.llm package"
        raise LLMConfigError(
            f"prompt template {fname!r} not found in {where}",
            expected=f"a file {fname}",
            got=f"{type(e).__name__}: {e}",
            hint="Check the prompt version (e.g. 'v1') or the prompt directory.",
        ) from e
    marks = list(_MARKER.finditer(text))
    if not marks:
        raise LLMConfigError(
            f"prompt template {fname!r} has no messages",
            expected="lines like <!-- role: system --> starting each message",
            got=f"{len(text)} characters without a role marker",
            hint="Add the role markers.",
        )
    parts: list[tuple[Literal["system", "user", "assistant"], str]] = []
    for i, m in enumerate(marks):
        end = marks[i + 1].start() if i + 1 < len(marks) else len(text)
        chat_role: Literal["system", "user", "assistant"] = m.group(1)  # type: ignore[assignment]
        parts.append((chat_role, text[m.end() : end].strip("\n")))
    used = {p.group(1) for _, body in parts for p in _PLACEHOLDER.finditer(body)}
    unknown = used - _FIELDS[role]
    if unknown:
        raise LLMConfigError(
            f"prompt template {fname!r} uses unknown placeholders",
            expected=f"only {sorted(_FIELDS[role])}",
            got=str(sorted(unknown)),
            hint="Fix the placeholder names in the template.",
        )
    digest = hashlib.sha256(text.encode("utf-8")).hexdigest()[:8]
    return _Template(role=role, version=version, parts=tuple(parts), digest=digest)


def prompt_version(role: str, version: str = "v1", *, prompt_dir: str | Path | None = None) -> str:
    """The label recorded in `LLMExchange.prompt_version`: `<role>.<version>+<sha8>`.

    The content digest tells apart two edits of a template that kept the same version.

    Raises:
        LLMConfigError: unknown role, or the template is missing or invalid.
    """
    t = _load(role, version, str(prompt_dir) if prompt_dir is not None else None)
    return f"{role}.{version}+{t.digest}"


def role_for_request(request: Message) -> str:
    """The prompt role that answers a request of this type.

    Raises:
        LLMConfigError: the request type has no prompt.
    """
    for role, tp in _REQUEST_TYPES.items():
        if isinstance(request, tp):
            return role
    raise LLMConfigError(
        "no prompt for this request",
        expected="a SimplifyRequest, SolveRequest, SummarizeRequest or CritiqueRequest",
        got=type(request).__name__,
        hint="Pass one of those request types.",
    )


def render_prompt(
    role: str,
    request: Message,
    *,
    version: str = "v1",
    prompt_dir: str | Path | None = None,
) -> list[ChatMessage]:
    """Render the chat messages for `role` from its typed request.

    Args:
        role: "simplifier" | "solver" | "summarizer" | "critic".
        request: the matching SimplifyRequest / SolveRequest / SummarizeRequest /
            CritiqueRequest.
        version: template version ("v1" reads `<role>.v1.md`).
        prompt_dir: a directory of templates to use instead of the packaged ones.

    Raises:
        LLMConfigError: unknown role, request of the wrong type, or a bad template.
    """
    _check_role(role)
    expected = _REQUEST_TYPES[role]
    if not isinstance(request, expected):
        raise LLMConfigError(
            f"wrong request for the {role} prompt",
            expected=expected.__name__,
            got=type(request).__name__,
            hint="Render each role's prompt from its own request type.",
        )
    t = _load(role, version, str(prompt_dir) if prompt_dir is not None else None)
    values = _values(role, request)

    def fill(m: re.Match[str]) -> str:
        return values[m.group(1)]

    out: list[ChatMessage] = []
    for chat_role, body in t.parts:
        text = _PLACEHOLDER.sub(fill, body)
        # Empty optional sections (no demos, no feedback) would leave runs of blank lines.
        text = re.sub(r"\n{3,}", "\n\n", text).strip()
        out.append(ChatMessage(role=chat_role, content=text))
    return out


def build_call(
    role: str,
    request: Message,
    *,
    version: str = "v1",
    params: dict[str, Any] | None = None,
    prompt_dir: str | Path | None = None,
) -> LLMCall:
    """An `LLMCall` for `role`: rendered messages, the request, and the output JSON schema.

    The schema is attached for every JSON-answering role; the openai backend sends it only
    when the model config enables `json_schema`.
    """
    return LLMCall(
        role=role,
        messages=render_prompt(role, request, version=version, prompt_dir=prompt_dir),
        request=request,
        params=dict(params or {}),
        response_schema=response_schema(role),
    )


def _values(role: str, request: Message) -> dict[str, str]:
    match request:
        case SimplifyRequest():
            return {"scene": render_scene(request.scene), "instruction": request.instruction}
        case SolveRequest():
            return {
                "scene": render_scene(request.scene),
                "apis": render_apis(request.apis, with_source=True),
                "demos": _render_demos(request.demos),
                "instruction": request.instruction,
                "tasks": _render_tasks(request.tasks),
                "feedback": _render_feedback(request),
            }
        case SummarizeRequest():
            return {
                "apis": render_apis(request.apis, with_source=True),
                "instruction": request.instruction,
                "tasks": _render_tasks(request.tasks),
                "code": request.code.strip(),
            }
        case CritiqueRequest():
            return {
                "apis": render_apis([], with_source=False),
                "proposal": _render_proposal(request.proposal),
                "original_code": request.original_code.strip(),
            }
    raise AssertionError(f"unhandled request type for {role}")  # pragma: no cover


# --- rendering pieces ------------------------------------------------------------------------


def _num(x: float, digits: int = 3) -> str:
    s = f"{round(x, digits):.{digits}f}"
    return "0." + "0" * digits if s == "-0." + "0" * digits else s


def _vec(v: Sequence[float]) -> str:
    return "(" + ", ".join(_num(x) for x in v) + ")"


def render_scene(scene: SceneObservation) -> str:
    """The scene as prompt text: every object with kind, colour, shape, aliases, position.

    Positions are rounded to millimetres and yaw to degrees, so tiny simulator noise does not
    change the prompt (and replay keeps matching).
    """
    source = "ground truth" if scene.source == "ground_truth" else "perception"
    head = f"Scene {scene.scene!r} (from {source}"
    if scene.source != "ground_truth" and scene.confidence < 1.0:
        head += f", confidence {scene.confidence:.2f}"
    lines = [
        head + ").",
        "Positions are world coordinates in metres: x forward (away from the robot), y left, z up.",
        f"Gripper: at {_vec(scene.gripper_pos)} in the robot frame, state {scene.gripper_state}.",
        "Objects:",
    ]
    if not scene.objects:
        lines.append("- (none observed)")
    for o in scene.objects:
        bits: list[str] = [o.kind]
        if o.color:
            bits.append(f"colour {o.color}")
        if o.shape:
            bits.append(f"shape {o.shape}")
        if o.aliases:
            bits.append("also called " + ", ".join(o.aliases))
        bits.append(f"at {_vec(o.position)}")
        bits.append(f"yaw {math.degrees(o.yaw):+.0f} deg")
        if o.fixed is True:
            bits.append("fixed in place (cannot be moved)")
        elif o.fixed is False:
            bits.append("movable")
        if o.mass is not None:
            bits.append(f"mass {o.mass:.3f} kg")
        if o.confidence < 1.0:
            bits.append(f"detection confidence {o.confidence:.2f}")
        lines.append(f"- {o.name}: " + "; ".join(bits))
    if any(o.kind == "block" and o.mass is None for o in scene.objects):
        lines.append("Masses not listed are unknown; get_obj_mass(name) measures them.")
    lines.extend(f"Note: {n}" for n in scene.notes)
    return "\n".join(lines)


def _merge_apis(extra: Sequence[ApiDef]) -> tuple[list[ApiDef], list[ApiDef]]:
    by_name = {a.name: a for a in BUILTIN_APIS}
    order = [a.name for a in BUILTIN_APIS]
    for a in extra:
        if a.name not in by_name:
            order.append(a.name)
        by_name[a.name] = a
    apis = [by_name[n] for n in order]
    return [a for a in apis if a.builtin], [a for a in apis if not a.builtin]


def render_apis(apis: Sequence[ApiDef], *, with_source: bool = True) -> str:
    """The built-in robot API plus `apis` (learned ones with their source) as prompt text.

    An entry of `apis` with a built-in's name replaces that built-in's description.
    """
    builtins, learned = _merge_apis(apis)
    lines = ["Robot API, built in (each called as pri.<name>):"]
    for a in builtins:
        lines.append(f"- pri.{a.signature}")
        lines.append(f"  {a.doc}")
    if learned:
        lines.append("")
        lines.append("Learned APIs, built from the ones above (also called as pri.<name>):")
        for a in learned:
            lines.append(f"- pri.{a.signature}")
            lines.append(f"  {a.doc}")
            if with_source and a.source.strip():
                lines.append("```python")
                lines.append(a.source.strip())
                lines.append("```")
    return "\n".join(lines)


def _render_demos(demos: Sequence[Demonstration]) -> str:
    if not demos:
        return ""
    lines = ["Demonstrations of similar tasks:"]
    for i, d in enumerate(demos, start=1):
        lines.append("")
        lines.append(f"Demonstration {i}. Task: {d.task}")
        if d.thought.strip():
            lines.append(f"Thought: {d.thought.strip()}")
        lines.append("```python")
        lines.append(_strip_fence(d.code))
        lines.append("```")
    return "\n".join(lines)


def _strip_fence(code: str) -> str:
    # Demonstrations seeded from LDIP-style files may keep their ```python fences.
    m = _FENCE.search(code)
    return (m.group(2) if m else code).strip()


def _render_tasks(tasks: Sequence[str]) -> str:
    if not tasks:
        return "(none given: work from the request)"
    return "\n".join(f"{i}. {t}" for i, t in enumerate(tasks, start=1))


def _render_feedback(req: SolveRequest) -> str:
    if not req.feedback and not req.previous_code:
        return ""
    lines = ["", f"Your previous attempt (attempt {max(1, req.attempt - 1)}) failed."]
    if req.previous_code.strip():
        lines += ["Its code:", "```python", req.previous_code.strip(), "```"]
    if req.feedback.strip():
        lines += ["What went wrong:", req.feedback.strip()]
    lines.append("Write the whole program again with the problem fixed.")
    return "\n".join(lines)


def _render_proposal(p: SkillProposal) -> str:
    lines: list[str] = []
    if p.api is None:
        lines.append("API: (none proposed)")
    else:
        lines += [
            f"API name: {p.api.name}",
            f"Signature: {p.api.signature}",
            f"Doc: {p.api.doc}",
            "Source:",
            "```python",
            p.api.source.strip(),
            "```",
        ]
    if p.demo is None:
        lines.append("Demonstration: (none proposed)")
    else:
        lines += [f"Demonstration task: {p.demo.task}"]
        if p.demo.thought.strip():
            lines.append(f"Demonstration thought: {p.demo.thought.strip()}")
        lines += ["Demonstration code:", "```python", _strip_fence(p.demo.code), "```"]
    return "\n".join(lines)


# --- output schemas --------------------------------------------------------------------------

_STR: dict[str, Any] = {"type": "string"}
_STRS: dict[str, Any] = {"type": "array", "items": _STR}


def _obj(props: dict[str, Any]) -> dict[str, Any]:
    # OpenAI's strict mode wants every property required and no extra properties.
    return {
        "type": "object",
        "properties": props,
        "required": list(props),
        "additionalProperties": False,
    }


_SCHEMAS: dict[str, dict[str, Any] | None] = {
    "simplifier": _obj({"tasks": _STRS, "unresolved": _STRS, "cannot": _STR}),
    "solver": None,
    "summarizer": _obj(
        {
            "api": {
                "anyOf": [
                    _obj({"name": _STR, "signature": _STR, "doc": _STR, "source": _STR}),
                    {"type": "null"},
                ]
            },
            "demo": {
                "anyOf": [_obj({"task": _STR, "thought": _STR, "code": _STR}), {"type": "null"}]
            },
            "reason": _STR,
        }
    ),
    "critic": _obj({"accept": {"type": "boolean"}, "reason": _STR}),
}


def response_schema(role: str) -> dict[str, Any] | None:
    """JSON Schema of the role's answer for structured output; None for the solver (code).

    Raises:
        LLMConfigError: unknown role.
    """
    _check_role(role)
    return copy.deepcopy(_SCHEMAS[role])


# --- parsers ---------------------------------------------------------------------------------


class SimplifierAnswer(msgspec.Struct, frozen=True, kw_only=True):
    """The simplifier's answer: explicit minimal tasks, unresolved phrases, or why not."""

    tasks: list[str]
    unresolved: list[str] = []
    cannot: str = ""


class SolverAnswer(msgspec.Struct, frozen=True, kw_only=True):
    """The solver's answer: policy code and the reasoning written before it."""

    code: str
    thought: str = ""


class SummarizerAnswer(msgspec.Struct, frozen=True, kw_only=True):
    """A proposed learned API and a demonstration using it, or nulls and a reason."""

    api: ApiDef | None = None
    demo: Demonstration | None = None
    reason: str = ""


class CriticAnswer(msgspec.Struct, frozen=True, kw_only=True):
    """The critic's verdict on a skill proposal."""

    accept: bool
    reason: str = ""


class _ApiJSON(msgspec.Struct, kw_only=True):
    name: str
    signature: str
    doc: str = ""
    source: str


class _DemoJSON(msgspec.Struct, kw_only=True):
    task: str
    code: str
    thought: str = ""


class _SummaryJSON(msgspec.Struct):
    api: _ApiJSON | None = None
    demo: _DemoJSON | None = None
    reason: str = ""


class _SimplifierJSON(msgspec.Struct):
    tasks: list[str] = []
    unresolved: list[str] = []
    cannot: str = ""


class _CriticJSON(msgspec.Struct):
    accept: bool
    reason: str = ""


_JSON_FENCE = re.compile(r"```[ \t]*(?:json)?[ \t]*\n(.*?)```", re.S | re.I)
_FENCE = re.compile(r"```[ \t]*([A-Za-z0-9_+-]*)[ \t]*\n(.*?)```", re.S)


def _json_object(text: str, role: str, example: str) -> Any:
    """The first JSON object in `text` (models wrap JSON in fences or chat around it)."""
    body = text.strip()
    m = _JSON_FENCE.search(body)
    if m:
        body = m.group(1).strip()
    start = body.find("{")
    if start < 0:
        raise LLMMalformedResponse(
            what=f"{role} answer",
            expected=f"a JSON object like {example}",
            got=text,
            hint="The model did not answer in JSON: enable `json_schema` in its model config "
            "or use a model that follows the format.",
        )
    try:
        obj, _ = json.JSONDecoder().raw_decode(body, start)
    except json.JSONDecodeError as e:
        raise LLMMalformedResponse(
            what=f"{role} answer",
            expected=f"valid JSON like {example}",
            got=text,
            hint=f"The JSON is broken ({e.msg} at char {e.pos}); it may have been cut off by "
            "`max_tokens`, or the model needs `json_schema` enabled.",
        ) from e
    return obj


def _convert(obj: Any, tp: type[Any], role: str, text: str, example: str) -> Any:
    try:
        return msgspec.convert(obj, tp)
    except msgspec.ValidationError as e:
        raise LLMMalformedResponse(
            what=f"{role} answer",
            expected=f"an object like {example}",
            got=text,
            hint=f"The JSON has the wrong shape: {e}.",
        ) from e


_SIMPLIFIER_EXAMPLE = '{"tasks": ["..."], "unresolved": [], "cannot": ""}'
_SUMMARIZER_EXAMPLE = (
    '{"api": {"name", "signature", "doc", "source"}, "demo": {"task", "thought", "code"}, '
    '"reason": ""}'
)
_CRITIC_EXAMPLE = '{"accept": true, "reason": "..."}'


def parse_simplifier(text: str) -> SimplifierAnswer:
    """Parse `{"tasks": [...], "unresolved": [...], "cannot": ""}`.

    Empty task strings are dropped.

    Raises:
        LLMMalformedResponse: not that JSON, or neither tasks nor a `cannot` reason.
    """
    obj = _json_object(text, "simplifier", _SIMPLIFIER_EXAMPLE)
    raw: _SimplifierJSON = _convert(obj, _SimplifierJSON, "simplifier", text, _SIMPLIFIER_EXAMPLE)
    tasks = [t.strip() for t in raw.tasks if t.strip()]
    if not tasks and not raw.cannot.strip():
        raise LLMMalformedResponse(
            what="simplifier answer",
            expected="at least one task, or a non-empty 'cannot' reason",
            got=text,
            hint="The model returned nothing to do; check the instruction reached it.",
        )
    return SimplifierAnswer(
        tasks=tasks,
        unresolved=[u.strip() for u in raw.unresolved if u.strip()],
        cannot=raw.cannot.strip(),
    )


def parse_solver(text: str) -> SolverAnswer:
    """Parse optional reasoning followed by exactly one fenced python block.

    A block tagged `python`/`py`/`python3` is taken; an untagged block is accepted when it is
    the only block. Text after the block is ignored.

    Raises:
        LLMMalformedResponse: no block, an unclosed block, several python blocks, or empty code.
    """
    blocks = list(_FENCE.finditer(text))
    tagged = [b for b in blocks if b.group(1).lower() in ("python", "py", "python3")]
    if len(tagged) > 1:
        raise LLMMalformedResponse(
            what="solver answer",
            expected="exactly one ```python block",
            got=text,
            hint=f"The answer has {len(tagged)} python blocks; the whole program must be in one.",
        )
    if tagged:
        block = tagged[0]
    elif len(blocks) == 1 and blocks[0].group(1) == "":
        block = blocks[0]
    else:
        unclosed = text.count("```") % 2 == 1
        raise LLMMalformedResponse(
            what="solver answer",
            expected="reasoning (optional) then one ```python fenced block",
            got=text,
            hint=(
                "The code block is not closed: the answer was probably cut off by `max_tokens`."
                if unclosed
                else "No python code block found: the model must answer with ```python ... ```."
            ),
        )
    code = block.group(2).strip()
    if not code:
        raise LLMMalformedResponse(
            what="solver answer",
            expected="a non-empty python block",
            got=text,
            hint="The code block is empty.",
        )
    thought = text[: block.start()].strip()
    thought = re.sub(r"^(thought|reasoning)\s*:\s*", "", thought, flags=re.I)
    return SolverAnswer(code=code + "\n", thought=thought)


def parse_summarizer(text: str) -> SummarizerAnswer:
    """Parse `{"api": {...} | null, "demo": {...} | null, "reason": ""}` into wire types.

    The API becomes a learned `ApiDef` (`builtin=False`); the demonstration gets a content
    id (`demo-<sha8>`) and lists the API among its `apis`.

    Raises:
        LLMMalformedResponse: not that JSON, an API name that is not a Python identifier, or
            a source that does not define the named function.
    """
    obj = _json_object(text, "summarizer", _SUMMARIZER_EXAMPLE)
    raw: _SummaryJSON = _convert(obj, _SummaryJSON, "summarizer", text, _SUMMARIZER_EXAMPLE)
    api: ApiDef | None = None
    if raw.api is not None:
        name = raw.api.name.strip()
        if not name.isidentifier() or keyword.iskeyword(name):
            raise LLMMalformedResponse(
                what="summarizer answer",
                expected="api.name to be a Python identifier",
                got=text,
                hint=f"{name!r} cannot name a function; the model must use snake_case.",
            )
        if not re.search(rf"^\s*def\s+{re.escape(name)}\s*\(", raw.api.source, re.M):
            raise LLMMalformedResponse(
                what="summarizer answer",
                expected=f"api.source to define `def {name}(...)`",
                got=text,
                hint="The source does not define the function it names.",
            )
        api = ApiDef(
            name=name,
            signature=raw.api.signature.strip(),
            doc=raw.api.doc.strip(),
            source=raw.api.source.strip() + "\n",
            builtin=False,
        )
    demo: Demonstration | None = None
    if raw.demo is not None:
        code = _strip_fence(raw.demo.code) + "\n"
        digest = hashlib.sha256((raw.demo.task + "\0" + code).encode("utf-8")).hexdigest()[:8]
        demo = Demonstration(
            id=f"demo-{digest}",
            task=raw.demo.task.strip(),
            thought=raw.demo.thought.strip(),
            code=code,
            apis=[api.name] if api is not None else [],
            source="summarizer",
        )
    return SummarizerAnswer(api=api, demo=demo, reason=raw.reason.strip())


def parse_critic(text: str) -> CriticAnswer:
    """Parse `{"accept": bool, "reason": str}`.

    Raises:
        LLMMalformedResponse: not that JSON (e.g. `accept` is not a boolean).
    """
    obj = _json_object(text, "critic", _CRITIC_EXAMPLE)
    raw: _CriticJSON = _convert(obj, _CriticJSON, "critic", text, _CRITIC_EXAMPLE)
    return CriticAnswer(accept=raw.accept, reason=raw.reason.strip())
