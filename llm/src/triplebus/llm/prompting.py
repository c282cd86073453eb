"""The prompt-template engine every role renders with, and the pieces several roles share.

A role owns its prompts: its package holds the templates (`prompts/<role>.<version>.md`,
package data) and declares a `RolePrompt` naming its request type, the placeholders its
templates may use, how a request fills them, and the JSON schema of its answer. This module
knows no role.

A template is Markdown split into chat messages by `<!-- role: system|user|assistant -->`
marker lines; text before the first marker is a header comment. `{{name}}` placeholders are
filled in one pass (a value containing `{{...}}` is never expanded again).

Rendering is deterministic (positions rounded, fixed ordering), because the replay backend
matches prompts byte for byte: changing what a role renders for a request is a new prompt
version, never an edit of an old one.
"""

from __future__ import annotations

import copy
import functools
import hashlib
import json
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Generic, Literal, TypeVar

import msgspec
from triplebus.llm._errors import LLMConfigError, LLMMalformedResponse
from triplebus.llm._types import LLMCall
from triplebus.policy.api import builtin_api_defs
from triplebus.schemas import ApiDef, ChatMessage, Message, SceneObservation

__all__ = [
    "CHARS_PER_TOKEN",
    "FENCE",
    "RolePrompt",
    "estimate_tokens",
    "json_answer",
    "render_apis",
    "render_scene",
    "render_tasks",
    "strict_object",
    "strip_fence",
]

R = TypeVar("R", bound=Message)
T = TypeVar("T")

_MARKER = re.compile(r"^<!--\s*role:\s*(system|user|assistant)\s*-->[ \t]*$", re.M)
_PLACEHOLDER = re.compile(r"\{\{\s*([a-z_]+)\s*\}\}")

FENCE = re.compile(r"```[ \t]*([A-Za-z0-9_+-]*)[ \t]*\n(.*?)```", re.S)
"""A closed fenced block: group 1 is its language tag, group 2 its body."""


@dataclass(frozen=True)
class _Template:
    parts: tuple[tuple[Literal["system", "user", "assistant"], str], ...]
    digest: str


@dataclass(frozen=True)
class RolePrompt(Generic[R]):
    """One role's prompts: where its templates are and how its request fills them.

    Attributes:
        role: the role name recorded on exchanges ("solver", "critic", ...).
        request_type: the typed request the role answers.
        package: the package whose `prompts/` folder holds `<role>.<version>.md`.
        fields: the placeholders its templates may use.
        values: the placeholder texts for one request.
        schema: JSON Schema of the answer for structured output; None for free text (code).
        schema_for: the answer's schema for one request and template version, where it
            depends on them (the simplifier's v3 admits only the scene's object names); its
            None falls back to `schema`.
        shrink: a smaller request for a prompt that does not fit the model's context window
            (one step, e.g. one demonstration fewer), or None when nothing more can go.
    """

    role: str
    request_type: type[R]
    package: str
    fields: frozenset[str]
    values: Callable[[R], dict[str, str]]
    schema: dict[str, Any] | None = None
    schema_for: Callable[[R, str], dict[str, Any] | None] | None = None
    shrink: Callable[[R], R | None] | None = None

    def version_label(self, version: str = "v1", *, prompt_dir: str | Path | None = None) -> str:
        """The label recorded in `LLMExchange.prompt_version`: `<role>.<version>+<sha8>`.

        The content digest tells apart two edits of a template that kept the same version.

        Raises:
            LLMConfigError: the template is missing or invalid.
        """
        return f"{self.role}.{version}+{self._template(version, prompt_dir).digest}"

    def render(
        self, request: R, *, version: str = "v1", prompt_dir: str | Path | None = None
    ) -> list[ChatMessage]:
        """The chat messages for `request` from template `<role>.<version>.md`.

        Args:
            request: the role's typed request.
            version: template version ("v1" reads `<role>.v1.md`).
            prompt_dir: a directory of templates to use instead of the packaged ones.

        Raises:
            LLMConfigError: a request of another type, or a missing or bad template.
        """
        if not isinstance(request, self.request_type):
            raise LLMConfigError(
                f"wrong request for the {self.role} prompt",
                expected=self.request_type.__name__,
                got=type(request).__name__,
                hint="Render each role's prompt from its own request type.",
            )
        template = self._template(version, prompt_dir)
        values = self.values(request)

        def fill(m: re.Match[str]) -> str:
            return values[m.group(1)]

        out: list[ChatMessage] = []
        for chat_role, body in template.parts:
            text = _PLACEHOLDER.sub(fill, body)
            # Empty optional sections (no demos, no feedback) would leave runs of blank lines.
            text = re.sub(r"\n{3,}", "\n\n", text).strip()
            out.append(ChatMessage(role=chat_role, content=text))
        return out

    def call(
        self,
        request: R,
        *,
        version: str = "v1",
        params: dict[str, Any] | None = None,
        prompt_dir: str | Path | None = None,
    ) -> LLMCall:
        """An `LLMCall`: the rendered messages, the request itself, and the answer schema.

        The schema is attached for every JSON-answering role; the openai backend sends it only
        when the model config enables `json_schema`.
        """
        return LLMCall(
            role=self.role,
            messages=self.render(request, version=version, prompt_dir=prompt_dir),
            request=request,
            params=dict(params or {}),
            response_schema=self.response_schema(request, version),
        )

    def fitted_call(
        self,
        request: R,
        *,
        context_tokens: int,
        max_tokens: int,
        version: str = "v1",
        params: dict[str, Any] | None = None,
        prompt_dir: str | Path | None = None,
    ) -> LLMCall:
        """`call`, with the request shrunk until prompt and answer fit `context_tokens`.

        The prompt's size is estimated, not counted (`estimate_tokens`); 0 context tokens
        means unknown, and the call is built as it is.

        Raises:
            LLMConfigError: the prompt does not fit even with everything optional left out.
        """
        kw: dict[str, Any] = {"version": version, "params": params, "prompt_dir": prompt_dir}
        if context_tokens <= 0:
            return self.call(request, **kw)
        current = request
        while True:
            call = self.call(current, **kw)
            need = estimate_tokens(call.messages) + max_tokens
            if need <= context_tokens:
                return call
            smaller = self.shrink(current) if self.shrink is not None else None
            if smaller is None:
                break
            current = smaller
        raise LLMConfigError(
            f"the {self.role} prompt does not fit the model's context window",
            expected=f"prompt + answer within {context_tokens} tokens",
            got=f"about {need} tokens ({max_tokens} of them for the answer) with nothing "
            "more to leave out",
            hint="Use a model with a larger context (the model service's `n_ctx`), a smaller "
            "`max_tokens`, or fewer demonstrations (the supervisor's `k`).",
        )

    def response_schema(
        self, request: R | None = None, version: str = "v1"
    ) -> dict[str, Any] | None:
        """The answer's JSON Schema for `request` and `version` (a copy: change it freely).

        Without a request, or where `schema_for` has none for it, the role's `schema`.
        """
        if request is not None and self.schema_for is not None:
            specific = self.schema_for(request, version)
            if specific is not None:
                return copy.deepcopy(specific)  # it may share parts with `schema`
        return copy.deepcopy(self.schema)

    def _template(self, version: str, prompt_dir: str | Path | None) -> _Template:
        return _load(
            self.package,
            f"{self.role}.{version}.md",
            self.fields,
            str(prompt_dir) if prompt_dir is not None else None,
        )


CHARS_PER_TOKEN = 3.0
"""For estimating prompt sizes: measured 3.57-3.94 characters per token for Qwen2.5-Coder's
tokenizer on the four roles' prompts; 3.0 errs on the side of too many tokens."""

_PER_MESSAGE = 8  # the chat template's role markers around each message


def estimate_tokens(messages: Sequence[ChatMessage]) -> int:
    """A generous estimate of how many tokens `messages` take in a chat template."""
    return sum(math.ceil(len(m.content) / CHARS_PER_TOKEN) + _PER_MESSAGE for m in messages)


@functools.lru_cache(maxsize=64)
def _load(package: str, fname: str, fields: frozenset[str], prompt_dir: str | None) -> _Template:
    try:
        if prompt_dir is None:
            text = (resources.files(package) / "prompts" / fname).read_text(encoding="utf-8")
        else:
            text = (Path(prompt_dir) / fname).read_text(encoding="utf-8")
    except (OSError, ModuleNotFoundError) as e:
        where = prompt_dir or f"the {package} package"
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
    unknown = used - fields
    if unknown:
        raise LLMConfigError(
            f"prompt template {fname!r} uses unknown placeholders",
            expected=f"only {sorted(fields)}",
            got=str(sorted(unknown)),
            hint="Fix the placeholder names in the template.",
        )
    digest = hashlib.sha256(text.encode("utf-8")).hexdigest()[:8]
    return _Template(parts=tuple(parts), digest=digest)


# --- pieces several roles render -------------------------------------------------------------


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


@functools.cache
def _builtins() -> tuple[ApiDef, ...]:
    # Without LDIP's three encapsulated APIs: the Summary stage is meant to learn such skills.
    return tuple(builtin_api_defs(include_encapsulated=False))


def _merge_apis(extra: Sequence[ApiDef]) -> tuple[list[ApiDef], list[ApiDef]]:
    by_name = {a.name: a for a in _builtins()}
    order = [a.name for a in _builtins()]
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


def render_tasks(tasks: Sequence[str]) -> str:
    """Minimal tasks as a numbered list."""
    if not tasks:
        return "(none given: work from the request)"
    return "\n".join(f"{i}. {t}" for i, t in enumerate(tasks, start=1))


def strip_fence(code: str) -> str:
    """The body of the first fenced block in `code`, or `code` itself (stripped)."""
    # Demonstrations seeded from LDIP-style files may keep their ```python fences.
    m = FENCE.search(code)
    return (m.group(2) if m else code).strip()


# --- JSON answers ----------------------------------------------------------------------------

_JSON_FENCE = re.compile(r"```[ \t]*(?:json)?[ \t]*\n(.*?)```", re.S | re.I)


def strict_object(props: dict[str, Any]) -> dict[str, Any]:
    """A JSON Schema object with exactly these properties, all required."""
    # OpenAI's strict mode wants every property required and no extra properties.
    return {
        "type": "object",
        "properties": props,
        "required": list(props),
        "additionalProperties": False,
    }


def json_answer(text: str, tp: type[T], *, role: str, example: str) -> T:
    """The first JSON object in `text`, converted to `tp`.

    Models wrap JSON in fences or chat around it; both are tolerated.

    Raises:
        LLMMalformedResponse: no JSON object, broken JSON, or the wrong shape for `tp`.
    """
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
    try:
        return msgspec.convert(obj, tp)
    except msgspec.ValidationError as e:
        raise LLMMalformedResponse(
            what=f"{role} answer",
            expected=f"an object like {example}",
            got=text,
            hint=f"The JSON has the wrong shape: {e}.",
        ) from e
