"""The solver's prompts, its answer and the parser every backend's reply goes through.

Templates: `prompts/solver.<version>.md` beside this module (`v1` is Triple-S; `cfr`,
`fltrnn` and `voyager` are the baselines' prompts), placeholders `{{scene}}`, `{{apis}}`,
`{{demos}}`, `{{instruction}}`, `{{tasks}}` and `{{feedback}}`. The answer is free text: a
little reasoning, then one ```python block with the whole program.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

import msgspec
from triplebus.llm import LLMMalformedResponse
from triplebus.llm.prompting import (
    FENCE,
    RolePrompt,
    render_apis,
    render_scene,
    render_tasks,
    strip_fence,
)
from triplebus.schemas import Demonstration, SolveRequest

__all__ = ["PROMPT", "SolverAnswer", "parse_answer"]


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
        lines.append(strip_fence(d.code))
        lines.append("```")
    return "\n".join(lines)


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


def _values(req: SolveRequest) -> dict[str, str]:
    return {
        "scene": render_scene(req.scene),
        "apis": render_apis(req.apis, with_source=True),
        "demos": _render_demos(req.demos),
        "instruction": req.instruction,
        "tasks": render_tasks(req.tasks),
        "feedback": _render_feedback(req),
    }


PROMPT: RolePrompt[SolveRequest] = RolePrompt(
    role="solver",
    request_type=SolveRequest,
    package="triplebus.agents.solver",
    fields=frozenset({"scene", "apis", "demos", "instruction", "tasks", "feedback"}),
    values=_values,
    schema=None,  # the answer is code, not JSON
)


class SolverAnswer(msgspec.Struct, frozen=True, kw_only=True):
    """The solver's answer: policy code and the reasoning written before it."""

    code: str
    thought: str = ""


def parse_answer(text: str) -> SolverAnswer:
    """Parse optional reasoning followed by exactly one fenced python block.

    A block tagged `python`/`py`/`python3` is taken; an untagged block is accepted when it is
    the only block. Text after the block is ignored.

    Raises:
        LLMMalformedResponse: no block, an unclosed block, several python blocks, or empty code.
    """
    blocks = list(FENCE.finditer(text))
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
