"""The simplifier's prompt, its answer and the parser every backend's reply goes through.

Templates: `prompts/simplifier.<version>.md` beside this module, placeholders `{{scene}}` and
`{{instruction}}`. The answer is JSON: `{"tasks": [...], "unresolved": [...], "cannot": ""}`.

From v3 on, each task must match `task_pattern(scene, version)`: one of the templated task
forms with every object slot an exact name from the request's scene. A server that constrains
output by the schema (llama.cpp turns a `pattern` into its grammar) then cannot write a name
the scene does not have; small models otherwise write descriptions as names (`apple_block`).

v4 changes the forms, not the idea. Under a grammar the model commits to a form word by word,
so a form it wants but cannot write is bent into the nearest one that starts alike: with v3,
Qwen2.5-Coder-1.5B wrote "Place A on B" as "Place A 0.18 m forward of B", and "move 10 cm left
of the cup" as a plain "Move the gripper 0.10 m left". v4's forms share their opening words
with the request kinds they stand for ("Place A on B", "Place A into MUG", "Move the gripper
D m DIRECTION of OBJECT"), so the choice falls where the request's own words differ.

v5 keeps v4's forms and adds a first step: the answer begins with `objects`, one entry per
object the request speaks of: the request's own words, what they mean in the scene's terms
(`means`: one of the scene's colours or shapes, or "relation"), and the scene name. Qwen2.5-
Coder-1.5B under v4 chose wrong names for words such as "the colour of a sunflower", whose
meaning it knows when asked; writing the meaning first puts that knowledge before the choice.

v6 is v5 with examples and rule words taken from neither the benchmark nor the task
generator's vocabularies (v4 and v5 share "denim", "soot", "six-sided", "hover ... over" and
more with the held-out one, so they must not be measured on held-out suites), and an entry
"by mass" for an object chosen by a mass still to be measured.
"""

from __future__ import annotations

import re
from typing import Any

import msgspec
from triplebus.llm import LLMMalformedResponse
from triplebus.llm.prompting import RolePrompt, json_answer, render_scene, strict_object
from triplebus.schemas import SceneObservation, SimplifyRequest

__all__ = ["PROMPT", "SCENE_NAMED_VERSIONS", "SimplifierAnswer", "parse_answer", "task_pattern"]

_STRS = {"type": "array", "items": {"type": "string"}}

SCENE_NAMED_VERSIONS = frozenset({"v3", "v4", "v5", "v6"})
"""Template versions whose answer schema admits only the scene's names (`task_pattern`)."""

# Written for llama.cpp's grammar as well as for regex engines: its converter copies a
# backslash escape such as `\.` into the grammar, whose parser then refuses it ("unknown
# escape") and the server dies, so a literal dot is `[.]` and names are spelled literally.
_DOT = "[.]"
_DISTANCE = f"[0-9]{_DOT}[0-9]{{2}}"
_DIRECTION = "(forward|backward|left|right|up|down)"
# What a "Say:" task may hold: words and punctuation, never a quote or a backslash (the
# pattern sits inside a JSON string).
_SENTENCE = "[A-Za-z0-9 ,;:'()-]+"
_NAME = re.compile(r"[A-Za-z0-9_]+")
# v5's "words" of an object: the request's phrase, a few words; the bound keeps a model that
# does not close the string from spending the answer's budget on it.
_WORDS_MAX = 80


def _alternatives(names: list[str]) -> str:
    return "(" + "|".join(names) + ")"


def task_pattern(scene: SceneObservation, version: str = "v3") -> str:
    """The regular expression (anchored) that every task of `version` (v3, v4, or v5 and v6,
    whose forms are v4's) matches in this scene.

    The forms are those the template of that version teaches; an object slot takes an exact
    scene name, or "the lightest/heaviest of A, B and C" over scene names where the choice
    depends on masses still to be measured. Only mugs go after "into". A name that is not
    plain letters, digits and underscores cannot be written in this grammar, so it is left out.
    """
    if version not in SCENE_NAMED_VERSIONS:
        raise ValueError(
            f"simplifier {version} has no task grammar; those that do: "
            + ", ".join(sorted(SCENE_NAMED_VERSIONS))
        )
    d, r = _DISTANCE, _DIRECTION
    forms = [
        "Open the gripper",
        "Close the gripper",
        "Reset the robot to its home pose",
        f"Move the gripper {d} m {r}",
        f"Say: {_SENTENCE}",
    ]
    names = sorted({o.name for o in scene.objects if _NAME.fullmatch(o.name)})
    if names:
        n = _alternatives(names)
        obj = f"({n}|the (lightest|heaviest) of {n}(, {n})* and {n})"
        near = "to " if version == "v3" else ""  # v4: the relative move's words, then "of"
        forms += [
            f"Move the gripper {near}{d} m {r} of {obj}",
            f"Pick up {obj}",
            f"Place {obj} {d} m {r} of {obj}",
            f"Stack {obj} on {obj}",
            f"Place {obj} in the middle of {obj} and {obj}",
            f"Measure the mass of {n}",
        ]
        if version != "v3":
            forms.append(f"Place {obj} on {obj}")
        mugs = sorted({o.name for o in scene.objects if o.kind == "mug" and o.name in names})
        if mugs:
            forms.append(f"Put {obj} into {_alternatives(mugs)}")
            if version != "v3":
                forms.append(f"Place {obj} into {_alternatives(mugs)}")
    return "^(" + "|".join(forms) + f"){_DOT}$"


def _schema_for(req: SimplifyRequest, version: str) -> dict[str, Any] | None:
    if version not in SCENE_NAMED_VERSIONS:
        return None
    task = {"type": "string", "pattern": task_pattern(req.scene, version)}
    props: dict[str, Any] = {}
    names = sorted({o.name for o in req.scene.objects if _NAME.fullmatch(o.name)})
    if version in ("v5", "v6") and not names:
        props["objects"] = {"type": "array", "maxItems": 0}  # a scene with no object
    elif version in ("v5", "v6"):
        terms = {o.color for o in req.scene.objects} | {o.shape for o in req.scene.objects}
        meanings = [*sorted(t for t in terms if t and _NAME.fullmatch(t)), "relation"]
        entry = strict_object(
            {
                "words": {"type": "string", "maxLength": _WORDS_MAX},
                "means": {"enum": meanings},
                # v6: an object chosen by a mass still to be measured has no name yet
                "name": {"enum": [*names, "by mass"] if version == "v6" else names},
            }
        )
        props["objects"] = {"type": "array", "items": entry}
    props.update(
        tasks={"type": "array", "items": task},
        unresolved=_STRS,
        cannot={"type": "string"},
    )
    return strict_object(props)


def _values(req: SimplifyRequest) -> dict[str, str]:
    return {"scene": render_scene(req.scene), "instruction": req.instruction}


PROMPT: RolePrompt[SimplifyRequest] = RolePrompt(
    role="simplifier",
    request_type=SimplifyRequest,
    package="triplebus.agents.simplifier",
    fields=frozenset({"scene", "instruction"}),
    values=_values,
    schema=strict_object({"tasks": _STRS, "unresolved": _STRS, "cannot": {"type": "string"}}),
    schema_for=_schema_for,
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
