"""The summarizer's and the critic's prompts, their answers and parsers.

Templates beside this module: `prompts/summarizer.<version>.md` (placeholders `{{apis}}`,
`{{instruction}}`, `{{tasks}}`, `{{code}}`) and `prompts/critic.<version>.md` (`{{apis}}`,
`{{proposal}}`, `{{original_code}}`). Both answer JSON:
`{"api": {name, signature, doc, source} | null, "demo": {task, thought, code} | null,
"reason": ""}` and `{"accept": bool, "reason": ""}`.
"""

from __future__ import annotations

import ast
import bisect
import hashlib
import io
import keyword
import re
import tokenize
from typing import Any

import msgspec
from triplebus.llm import LLMMalformedResponse
from triplebus.llm.prompting import (
    RolePrompt,
    json_answer,
    render_apis,
    render_tasks,
    strict_object,
    strip_fence,
)
from triplebus.policy.parse import parse
from triplebus.schemas import (
    ApiDef,
    CritiqueRequest,
    Demonstration,
    SkillProposal,
    SummarizeRequest,
)

__all__ = [
    "CRITIC_PROMPT",
    "PROMPT",
    "CriticAnswer",
    "SummarizerAnswer",
    "parse_answer",
    "parse_critic_answer",
]

_STR: dict[str, Any] = {"type": "string"}


def _values(req: SummarizeRequest) -> dict[str, str]:
    return {
        "apis": render_apis(req.apis, with_source=True),
        "instruction": req.instruction,
        "tasks": render_tasks(req.tasks),
        "code": req.code.strip(),
    }


PROMPT: RolePrompt[SummarizeRequest] = RolePrompt(
    role="summarizer",
    request_type=SummarizeRequest,
    package="triplebus.agents.summarizer",
    fields=frozenset({"apis", "instruction", "tasks", "code"}),
    values=_values,
    schema=strict_object(
        {
            "api": {
                "anyOf": [
                    strict_object({"name": _STR, "signature": _STR, "doc": _STR, "source": _STR}),
                    {"type": "null"},
                ]
            },
            "demo": {
                "anyOf": [
                    strict_object({"task": _STR, "thought": _STR, "code": _STR}),
                    {"type": "null"},
                ]
            },
            "reason": _STR,
        }
    ),
)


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
        lines += ["Demonstration code:", "```python", strip_fence(p.demo.code), "```"]
    return "\n".join(lines)


def _critic_values(req: CritiqueRequest) -> dict[str, str]:
    return {
        "apis": render_apis([], with_source=False),
        "proposal": _render_proposal(req.proposal),
        "original_code": req.original_code.strip(),
    }


CRITIC_PROMPT: RolePrompt[CritiqueRequest] = RolePrompt(
    role="critic",
    request_type=CritiqueRequest,
    package="triplebus.agents.summarizer",
    fields=frozenset({"apis", "proposal", "original_code"}),
    values=_critic_values,
    schema=strict_object({"accept": {"type": "boolean"}, "reason": _STR}),
)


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


class _CriticJSON(msgspec.Struct):
    accept: bool
    reason: str = ""


_EXAMPLE = (
    '{"api": {"name", "signature", "doc", "source"}, "demo": {"task", "thought", "code"}, '
    '"reason": ""}'
)
_CRITIC_EXAMPLE = '{"accept": true, "reason": "..."}'


def parse_answer(text: str) -> SummarizerAnswer:
    """Parse `{"api": {...} | null, "demo": {...} | null, "reason": ""}` into wire types.

    The API becomes a learned `ApiDef` (`builtin=False`) whose source has its functions'
    annotations taken out (`_without_annotations`); the demonstration gets a content id
    (`demo-<sha8>`) and lists the API among its `apis`.

    Raises:
        LLMMalformedResponse: not that JSON, an API name that is not a Python identifier, or
            a source that does not define the named function.
    """
    raw = json_answer(text, _SummaryJSON, role="summarizer", example=_EXAMPLE)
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
            source=_without_annotations(raw.api.source.strip()) + "\n",
            builtin=False,
        )
    demo: Demonstration | None = None
    if raw.demo is not None:
        code = strip_fence(raw.demo.code) + "\n"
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


_MAX_STRIPPED = 100_000  # characters; the policy check refuses longer sources anyway


def _without_annotations(source: str) -> str:
    """`source` without the argument and return annotations of its functions.

    Models annotate the functions they write (Qwen2.5-Coder: `def move_to(distance: float)
    -> None:`), and the policy check refuses annotations, which run as code when the function
    is defined; the two skills its first successes taught were refused for that alone. An
    annotation does nothing a learned API needs, so its text is cut out (from its `:` or `->`
    to its end, with the brackets around it), the layout and the comments outside them kept, and
    the result goes to the same check as any source.

    The cut is kept only if it parses to exactly the tree of `source` with its annotations
    set to None, so it can never run code that the source did not (the check sees the same
    statements either way). Anything else (a source that does not parse, a layout the cut
    gets wrong, a source too long) returns `source` as it came, for the check to report.
    """
    if len(source) > _MAX_STRIPPED:
        return source
    try:
        return _cut_annotations(source.replace("\r\n", "\n").replace("\r", "\n")) or source
    except Exception:  # hostile or odd text: never an error of the summarizer, the check decides
        return source


def _cut_annotations(source: str) -> str | None:
    """`_without_annotations` for `\n`-only text; None where the cut would not be exact."""
    tree = parse(source)
    lines = io.StringIO(source).readlines()  # split as ast and tokenize split: on "\n" only
    line_at = [0]
    for line in lines:
        line_at.append(line_at[-1] + len(line))

    def char_at(row: int, col: int) -> int:
        return line_at[row - 1] + col

    def byte_col(row: int, col: int) -> int:  # ast columns count UTF-8 bytes, tokens characters
        return char_at(row, len(lines[row - 1].encode("utf-8")[:col].decode("utf-8")))

    tokens = [
        (char_at(*t.start), char_at(*t.end), t.string)
        for t in tokenize.generate_tokens(io.StringIO(source).readline)
        if t.type in (tokenize.OP, tokenize.NAME, tokenize.NUMBER, tokenize.STRING)
    ]
    starts = [t[0] for t in tokens]

    def cut_for(annotation: ast.expr, opener: str) -> tuple[int, int]:
        first = byte_col(annotation.lineno, annotation.col_offset)
        last = byte_col(annotation.end_lineno or 0, annotation.end_col_offset or 0)
        k = bisect.bisect_left(starts, first)  # the annotation's first token
        i = k - 1
        while tokens[i][2] != opener:  # back over the brackets that open around it
            i -= 1
        wrapped = sum(1 for t in tokens[i + 1 : k] if t[2] == "(")
        j = bisect.bisect_left(starts, last)  # the first token after it
        end = tokens[j - 1][1]
        for _ in range(wrapped):  # and over the brackets that close around it
            end, j = tokens[j][1], j + 1
        begin = tokens[i][0]
        if opener == "->":
            while begin > 0 and source[begin - 1] in " \t":
                begin -= 1
        return begin, end

    cuts: list[tuple[int, int]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            a = node.args
            for arg in [*a.posonlyargs, *a.args, *a.kwonlyargs, a.vararg, a.kwarg]:
                if arg is not None and arg.annotation is not None:
                    cuts.append(cut_for(arg.annotation, ":"))
                    arg.annotation = None
            if node.returns is not None:
                cuts.append(cut_for(node.returns, "->"))
                node.returns = None
    if not cuts:
        return source
    cut = source
    for begin, end in sorted(cuts, reverse=True):
        cut = cut[:begin] + cut[end:]
    return cut if ast.dump(parse(cut)) == ast.dump(tree) else None


def parse_critic_answer(text: str) -> CriticAnswer:
    """Parse `{"accept": bool, "reason": str}`.

    Raises:
        LLMMalformedResponse: not that JSON (e.g. `accept` is not a boolean).
    """
    raw = json_answer(text, _CriticJSON, role="critic", example=_CRITIC_EXAMPLE)
    return CriticAnswer(accept=raw.accept, reason=raw.reason.strip())
