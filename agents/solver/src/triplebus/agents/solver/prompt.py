"""The solver's prompts, its answer and the parser every backend's reply goes through.

Templates: `prompts/solver.<version>.md` beside this module (`v1` is Triple-S, `v2` Triple-S
for small models, `v3` v2 with the conventions its programs broke; `cfr`, `fltrnn` and
`voyager` are the baselines' prompts), placeholders
`{{scene}}`, `{{apis}}`, `{{demos}}`, `{{instruction}}`, `{{tasks}}`, `{{tasks_with_offsets}}`
and `{{feedback}}`. The answer is free text: a little reasoning, then one ```python block with
the whole program.
"""

from __future__ import annotations

import ast
import re
import textwrap
from collections.abc import Sequence
from typing import Literal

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
from triplebus.policy.parse import parse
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


def _render_task_section(req: SolveRequest) -> str:
    # A request without `unresolved` or `cannot` renders exactly as before these fields existed,
    # so recorded logs keep replaying.
    if not req.tasks and req.cannot:
        return (
            f"(none: the request cannot be done as asked: {req.cannot.strip()} "
            "Say so with pri.say(...) and do not move.)"
        )
    lines = [render_tasks(req.tasks)]
    if req.unresolved:
        lines.append(
            "Not resolved to any object in the scene (never guess an object for these; if a "
            "task needs one, say so with pri.say(...)):"
        )
        lines += [f"- {u}" for u in req.unresolved]
    if req.cannot:
        lines.append(f"Not all of the request can be done: {req.cannot.strip()}")
    return "\n".join(lines)


# Robot-frame unit vectors of the directions the simplifier writes (its prompt's rule 4).
_AXES: dict[str, tuple[int, int, int]] = {
    "forward": (1, 0, 0),
    "backward": (-1, 0, 0),
    "left": (0, 1, 0),
    "right": (0, -1, 0),
    "up": (0, 0, 1),
    "down": (0, 0, -1),
}
# "0.2 m left", "0.2 m to the left", "0.2 m to your left" (the robot's own: a person's "my
# left" is the simplifier's to resolve), "0.1 m above blue_block".
_DISTANCE = re.compile(
    r"(\d+(?:\.\d+)?)\s*m\s+(?:to\s+(?:the\s+|your\s+)?)?"
    r"(forwards?|backwards?|left|right|up|down|upwards?|downwards?|above|below)\b",
    re.IGNORECASE,
)


def _direction(word: str) -> tuple[int, int, int]:
    w = word.lower().removesuffix("s").removesuffix("ward")
    w = {"for": "forward", "back": "backward", "above": "up", "below": "down"}.get(w, w)
    return _AXES[w]


def _offsets(task: str) -> list[str]:
    """Each "D m DIRECTION" of a minimal task as its robot-frame offset, e.g.
    "0.10 m backward = np.array([-0.10, 0.0, 0.0])": the frame convention applied where the
    code is written. Small models wrote "backward" as -z and "left" as -x with the convention
    stated once in the system prompt (docs/MODELS.md)."""
    out = []
    for m in _DISTANCE.finditer(task):
        d = float(m.group(1))
        vec = ", ".join(f"{c * d:.2f}" if c else "0.0" for c in _direction(m.group(2)))
        out.append(f"{m.group(0)} = np.array([{vec}])")
    return out


def _render_tasks_with_offsets(req: SolveRequest) -> str:
    section = _render_task_section(req)
    if not req.tasks:
        return section
    lines = []
    for i, task in enumerate(req.tasks, start=1):
        found = _offsets(task)
        lines.append(f"{i}. {task}" + (f"  [offset: {'; '.join(found)}]" if found else ""))
    head = render_tasks(req.tasks)
    return "\n".join(lines) + section[len(head) :]


def _values(req: SolveRequest) -> dict[str, str]:
    return {
        "scene": render_scene(req.scene),
        "apis": render_apis(req.apis, with_source=True),
        "demos": _render_demos(req.demos),
        "instruction": req.instruction,
        "tasks": _render_task_section(req),
        "tasks_with_offsets": _render_tasks_with_offsets(req),
        "feedback": _render_feedback(req),
    }


def _shrink(req: SolveRequest) -> SolveRequest | None:
    """One step smaller for a small context window: demonstrations go first, the least
    similar (last retrieved) one at a time, then the sources of learned APIs (their
    signatures and docs stay, so the code can still call them)."""
    if req.demos:
        return msgspec.structs.replace(req, demos=req.demos[:-1])
    if any(a.source for a in req.apis):
        return msgspec.structs.replace(
            req, apis=[msgspec.structs.replace(a, source="") for a in req.apis]
        )
    return None


PROMPT: RolePrompt[SolveRequest] = RolePrompt(
    role="solver",
    request_type=SolveRequest,
    package="triplebus.agents.solver",
    fields=frozenset(
        {"scene", "apis", "demos", "instruction", "tasks", "tasks_with_offsets", "feedback"}
    ),
    values=_values,
    schema=None,  # the answer is code, not JSON
    shrink=_shrink,
)


class SolverAnswer(msgspec.Struct, frozen=True, kw_only=True):
    """The solver's answer: policy code and the reasoning written before it.

    `form` says how the code was written: "block" (one fenced block, as asked), "blocks"
    (several, joined), "unclosed" (the closing fence missing), "bare" (no fence); `repairs`
    lists what the parser changed to make it a program (each a short phrase).
    """

    code: str
    thought: str = ""
    form: Literal["block", "blocks", "unclosed", "bare"] = "block"
    repairs: list[str] = []


_PY_TAGS = ("python", "py", "python3")
_OPEN_FENCE = re.compile(r"```[ \t]*([A-Za-z0-9_+-]*)[ \t]*\n")
_MAIN_GUARD = re.compile(r"""^if\s+__name__\s*==\s*['"]__main__['"]\s*:\s*$""")
_NUMBERED = re.compile(r"^\s*\d+[.)]\s+\S")  # "1. Pick up block1." copied from the prompt


def _tree(code: str) -> ast.Module | None:
    # A degenerate answer can make the parser itself give up (deep nesting, huge input).
    try:
        return parse(code)
    except (SyntaxError, ValueError, RecursionError, MemoryError):
        return None


def _parses(code: str) -> bool:
    return _tree(code) is not None


def _calls_pri(code: str) -> bool:
    """Whether `code` is Python that calls the robot (`pri.<api>(...)`) somewhere."""
    tree = _tree(code)
    return tree is not None and any(
        isinstance(n, ast.Call)
        and isinstance(n.func, ast.Attribute)
        and isinstance(n.func.value, ast.Name)
        and n.func.value.id == "pri"
        for n in ast.walk(tree)
    )


def _holds(whole: str, part: str) -> bool:
    """Whether `part`'s lines appear in `whole` as one run of whole lines."""
    w = [line.rstrip() for line in whole.split("\n")]
    p = [line.rstrip() for line in part.split("\n")]
    return any(w[i : i + len(p)] == p for i in range(len(w) - len(p) + 1))


def _without_main_guard(code: str) -> str:
    """`if __name__ == "__main__":` blocks, which small models add out of habit, replaced by
    their bodies: the sandbox runs the program as it stands, and refuses `__name__`."""
    tree = _tree(code)
    if tree is None:
        return code
    lines = code.split("\n")
    for node in reversed(tree.body):
        if (
            isinstance(node, ast.If)
            and not node.orelse
            and _MAIN_GUARD.match(lines[node.lineno - 1])
        ):
            end = node.end_lineno or node.lineno
            body = textwrap.dedent("\n".join(lines[node.lineno : end]))
            lines[node.lineno - 1 : end] = body.split("\n")
    out = "\n".join(lines)
    return out if _parses(out) else code


def _code_blocks(text: str) -> tuple[list[re.Match[str]], str | None]:
    """The closed python (or untagged) blocks, and the body of a last block left unclosed."""
    closed = list(FENCE.finditer(text))
    tagged = [b for b in closed if b.group(1).lower() in _PY_TAGS]
    # Untagged blocks count only when none is tagged, and only those that are Python (an
    # untagged block of program output next to the code is not code).
    blocks = tagged or [b for b in closed if b.group(1) == "" and _parses(b.group(2))]
    tail_from = closed[-1].end() if closed else 0
    opened = _OPEN_FENCE.search(text, tail_from)
    tags = _PY_TAGS if tagged else (*_PY_TAGS, "")
    unclosed = None
    if opened and opened.group(1).lower() in tags and "```" not in text[opened.end() :]:
        unclosed = text[opened.end() :]
    return blocks, unclosed


def parse_answer(text: str) -> SolverAnswer:
    """The program in a solver's answer, as models really write it.

    Taken, in this order:
    - the fenced python blocks (tagged `python`/`py`/`python3`, or untagged ones that are
      Python when none is tagged; other languages are ignored). Several blocks, as small
      models write one per minimal task, are one program in their order, unless the last one
      holds all the others line for line (a final complete version), which is then taken
      alone;
    - a last block whose closing fence is missing, when what follows the opening fence is
      complete Python (a stop sequence or a forgotten fence); cut off mid-statement, it is
      refused as truncated;
    - an answer with no fence at all that is Python calling `pri.<api>(...)`.
    The reasoning is the text before the first block. An `if __name__ == "__main__":` guard
    is replaced by its body.

    Raises:
        LLMMalformedResponse: no code, code cut off, or an empty program.
    """
    blocks, unclosed = _code_blocks(text)
    pieces = [b.group(2).strip() for b in blocks]
    if unclosed is not None and unclosed.strip():
        if not _parses(unclosed):
            raise LLMMalformedResponse(
                what="solver answer",
                expected="a complete ```python block",
                got=text,
                hint="The code block is not closed and its code is cut off: the answer was "
                "probably cut off by `max_tokens`.",
            )
        pieces.append(unclosed.strip())
    start = blocks[0].start() if blocks else None
    if not pieces and "```" not in text and _calls_pri(text):
        pieces, start = [text.strip()], 0
    pieces = [p for p in pieces if p]
    if not pieces:
        raise LLMMalformedResponse(
            what="solver answer",
            expected="reasoning (optional) then one ```python fenced block",
            got=text,
            hint="No python code found: the model must answer with ```python ... ```."
            if "```" not in text
            else "The code block is empty.",
        )
    # A last block that holds every earlier one, line for line, is the complete version.
    whole = len(pieces) > 1 and all(_holds(pieces[-1], q) for q in pieces[:-1])
    code = pieces[-1] if whole else "\n".join(pieces)
    form: Literal["block", "blocks", "unclosed", "bare"]
    if start == 0 and not blocks and unclosed is None:
        form = "bare"
    elif unclosed is not None and unclosed.strip():
        form = "unclosed"
    else:
        form = "block" if len(pieces) == 1 or whole else "blocks"
    if start is None:
        opened = _OPEN_FENCE.search(text)
        start = opened.start() if opened else 0
    thought = text[:start].strip()
    thought = re.sub(r"^(thought|reasoning)\s*:\s*", "", thought, flags=re.I)
    repairs: list[str] = []
    if not _parses(code):
        # The task list copied into the code as lines "1. Pick up block1.": prose, not code.
        commented = "\n".join(
            "# " + line.strip() if _NUMBERED.match(line) else line for line in code.split("\n")
        )
        if commented != code and _parses(commented):
            code = commented
            repairs.append("numbered task lines made comments")
    unguarded = _without_main_guard(code)
    if unguarded != code:
        code = unguarded
        repairs.append("__main__ guard replaced by its body")
    return SolverAnswer(code=code + "\n", thought=thought, form=form, repairs=repairs)
