"""The simplifier's prompt, its answer and the parser every backend's reply goes through.

Templates: `prompts/simplifier.<version>.md` beside this module, placeholders `{{scene}}` and
`{{instruction}}`. The answer is JSON: `{"tasks": [...], "unresolved": [...], "cannot": ""}`.
"""

from __future__ import annotations

import msgspec
from triplebus.llm import LLMMalformedResponse
from triplebus.llm.prompting import RolePrompt, json_answer, render_scene, strict_object
from triplebus.schemas import SimplifyRequest

__all__ = ["PROMPT", "SimplifierAnswer", "parse_answer"]

_STRS = {"type": "array", "items": {"type": "string"}}


def _values(req: SimplifyRequest) -> dict[str, str]:
    return {"scene": render_scene(req.scene), "instruction": req.instruction}


PROMPT: RolePrompt[SimplifyRequest] = RolePrompt(
    role="simplifier",
    request_type=SimplifyRequest,
    package="triplebus.agents.simplifier",
    fields=frozenset({"scene", "instruction"}),
    values=_values,
    schema=strict_object({"tasks": _STRS, "unresolved": _STRS, "cannot": {"type": "string"}}),
)


class SimplifierAnswer(msgspec.Struct, frozen=True, kw_only=True):
    """The simplifier's answer: explicit minimal tasks, unresolved phrases, or why not."""

    tasks: list[str]
    unresolved: list[str] = []
    cannot: str = ""


class _AnswerJSON(msgspec.Struct):
    tasks: list[str] = []
    unresolved: list[str] = []
    cannot: str = ""


_EXAMPLE = '{"tasks": ["..."], "unresolved": [], "cannot": ""}'


def parse_answer(text: str) -> SimplifierAnswer:
    """Parse `{"tasks": [...], "unresolved": [...], "cannot": ""}`; empty tasks are dropped.

    Raises:
        LLMMalformedResponse: not that JSON, or neither tasks nor a `cannot` reason.
    """
    raw = json_answer(text, _AnswerJSON, role="simplifier", example=_EXAMPLE)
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
