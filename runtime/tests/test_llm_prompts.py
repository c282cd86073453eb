"""Prompt rendering from typed requests, output schemas, and the parsers roles use."""

from __future__ import annotations

import json
import math
from pathlib import Path

import jsonschema
import pytest
from triplebus.runtime.llm import (
    BUILTIN_APIS,
    ROLES,
    LLMConfigError,
    LLMMalformedResponse,
    build_call,
    parse_critic,
    parse_simplifier,
    parse_solver,
    parse_summarizer,
    prompt_version,
    render_prompt,
    response_schema,
)
from triplebus.schemas import (
    ApiDef,
    CritiqueRequest,
    Demonstration,
    Header,
    Message,
    ObjectObservation,
    SceneObservation,
    SimplifyRequest,
    SkillProposal,
    SolveRequest,
    SummarizeRequest,
)

H = Header(msg_id="sup/1", sender="sup", sent_ns=1, seq=1)


def scene(jitter: float = 0.0) -> SceneObservation:
    return SceneObservation(
        header=H,
        scene="partially_observable",
        objects=[
            ObjectObservation(
                name="block1",
                color="grey",
                shape="cube",
                aliases=["first_block"],
                position=(0.53727 + jitter, 0.22536, 0.44099),
                yaw=math.radians(26.1),
                mass=0.01,
                fixed=False,
            ),
            ObjectObservation(
                name="block4",
                color="grey",
                position=(0.70404, -0.23971, 0.44099),
                fixed=True,
            ),
            ObjectObservation(
                name="black_mug", kind="mug", color="black", position=(0.4417, -0.09788, 0.421)
            ),
        ],
        gripper_pos=(0.44898, -0.00145, 0.2384),
        notes=["block4 is welded to the table"],
    )


LEARNED = ApiDef(
    name="put_into_mug",
    signature="put_into_mug(obj: str, mug: str) -> None",
    doc="Drop obj into mug.",
    source="def put_into_mug(obj, mug):\n    pri.grab(obj)\n    pri.gripper_ctrl('open')\n",
    builtin=False,
)
DEMO = Demonstration(
    id="d1",
    task="Put block2 into white_mug.",
    thought="Grab it, move above the mug, open.",
    code="```python\npri.grab('block2')\npri.gripper_ctrl('open')```",
)


def requests() -> dict[str, Message]:
    return {
        "simplifier": SimplifyRequest(
            header=H, instruction="Put the heaviest movable block in the night mug", scene=scene()
        ),
        "solver": SolveRequest(
            header=H,
            instruction="Put block1 in the night mug",
            tasks=["Pick up block1.", "Put block1 into black_mug."],
            scene=scene(),
            demos=[DEMO],
            apis=[LEARNED],
            attempt=2,
            previous_code="pri.grab('block9')",
            feedback="ValueError at line 1: unknown object 'block9'",
        ),
        "summarizer": SummarizeRequest(
            header=H,
            instruction="Put block1 in the black mug",
            tasks=["Put block1 into black_mug."],
            code="pri.grab('block1')\npri.gripper_ctrl('open')\n",
            apis=[LEARNED],
        ),
        "critic": CritiqueRequest(
            header=H,
            proposal=SkillProposal(
                header=H,
                api=LEARNED,
                demo=Demonstration(id="", task="Put block1 into black_mug.", code="x()"),
            ),
            original_code="pri.grab('block1')",
        ),
    }


def text_of(role: str) -> str:
    return "\n".join(m.content for m in render_prompt(role, requests()[role]))


@pytest.mark.parametrize("role", ROLES)
def test_every_role_renders_system_then_user(role: str) -> None:
    messages = render_prompt(role, requests()[role])
    assert [m.role for m in messages] == ["system", "user"]
    assert all(m.content.strip() for m in messages)
    assert "{{" not in "".join(m.content for m in messages)
    assert "\n\n\n" not in "".join(m.content for m in messages)
    assert messages == render_prompt(role, requests()[role])  # deterministic


def test_scene_lists_names_aliases_rounded_positions_fixed_mass_and_notes() -> None:
    text = text_of("simplifier")
    assert "Put the heaviest movable block in the night mug" in text
    assert "- block1: block; colour grey; shape cube; also called first_block" in text
    assert "at (0.537, 0.225, 0.441)" in text  # millimetres, not raw floats
    assert "yaw +26 deg" in text
    assert "mass 0.010 kg" in text and "movable" in text
    assert "block4" in text and "fixed in place" in text
    assert "black_mug: mug; colour black" in text
    assert "Masses not listed are unknown" in text
    assert "Note: block4 is welded to the table" in text
    assert '"tasks"' in text and '"unresolved"' in text and '"cannot"' in text


def test_sub_millimetre_noise_does_not_change_the_prompt() -> None:
    a = render_prompt("simplifier", SimplifyRequest(header=H, instruction="x", scene=scene()))
    b = render_prompt(
        "simplifier", SimplifyRequest(header=H, instruction="x", scene=scene(jitter=1e-5))
    )
    assert a == b


def test_solver_prompt_has_apis_demos_tasks_and_feedback() -> None:
    text = text_of("solver")
    for api in BUILTIN_APIS:
        assert f"pri.{api.signature}" in text
        assert api.doc in text
    assert "pri.put_into_mug(obj: str, mug: str) -> None" in text
    assert "def put_into_mug(obj, mug):" in text  # learned API with its source
    assert "Demonstration 1. Task: Put block2 into white_mug." in text
    assert "Thought: Grab it, move above the mug, open." in text
    assert "pri.grab('block2')\npri.gripper_ctrl('open')\n```" in text  # fence normalised
    assert "1. Pick up block1.\n2. Put block1 into black_mug." in text
    assert "previous attempt (attempt 1) failed" in text
    assert "pri.grab('block9')" in text and "unknown object 'block9'" in text
    assert "```python" in text


def test_solver_prompt_without_demos_or_feedback_has_no_empty_sections() -> None:
    req = SolveRequest(header=H, instruction="Open the gripper", tasks=[], scene=scene())
    text = "\n".join(m.content for m in render_prompt("solver", req))
    assert "Demonstrations" not in text and "previous attempt" not in text
    assert "Learned APIs, built from" not in text


def test_request_api_overrides_builtin_of_same_name() -> None:
    better = ApiDef(name="grab", signature="grab(name: str) -> None", doc="CUSTOM GRAB DOC")
    req = SolveRequest(header=H, instruction="x", tasks=["x"], scene=scene(), apis=[better])
    text = "\n".join(m.content for m in render_prompt("solver", req))
    assert "CUSTOM GRAB DOC" in text and text.count("pri.grab(name: str)") == 1


def test_summarizer_and_critic_prompts() -> None:
    s = text_of("summarizer")
    assert "pri.grab('block1')" in s and "Put block1 into black_mug." in s
    assert "def put_into_mug" in s and '"api"' in s and '"demo"' in s
    c = text_of("critic")
    assert "API name: put_into_mug" in c and "def put_into_mug(obj, mug):" in c
    assert "Demonstration task: Put block1 into black_mug." in c
    assert "Original code:" in c and '"accept"' in c


def test_placeholders_in_values_are_not_expanded() -> None:
    req = SimplifyRequest(header=H, instruction="say {{scene}} literally", scene=scene())
    text = render_prompt("simplifier", req)[1].content
    assert "say {{scene}} literally" in text


def test_render_errors_are_typed() -> None:
    with pytest.raises(LLMConfigError, match="wrong request"):
        render_prompt("solver", requests()["simplifier"])
    with pytest.raises(LLMConfigError, match="no prompts for role"):
        render_prompt("planner", requests()["simplifier"])
    with pytest.raises(LLMConfigError, match="not found"):
        render_prompt("simplifier", requests()["simplifier"], version="v99")


def test_custom_prompt_dir_and_bad_placeholder(tmp_path: Path) -> None:
    (tmp_path / "simplifier.v2.md").write_text(
        "<!-- role: system -->\nTerse.\n<!-- role: user -->\n{{instruction}}\n"
    )
    req = SimplifyRequest(header=H, instruction="Open the gripper", scene=scene())
    msgs = render_prompt("simplifier", req, version="v2", prompt_dir=tmp_path)
    assert [m.content for m in msgs] == ["Terse.", "Open the gripper"]
    assert prompt_version("simplifier", "v2", prompt_dir=tmp_path).startswith("simplifier.v2+")
    (tmp_path / "simplifier.v3.md").write_text("<!-- role: user -->\n{{code}}\n")
    with pytest.raises(LLMConfigError, match="unknown placeholders"):
        render_prompt("simplifier", requests()["simplifier"], version="v3", prompt_dir=tmp_path)


def test_prompt_version_labels_role_version_and_content() -> None:
    v = prompt_version("solver")
    assert v.startswith("solver.v1+") and len(v) == len("solver.v1+") + 8


def test_build_call_attaches_request_and_schema() -> None:
    req = requests()["simplifier"]
    c = build_call("simplifier", req, params={"seed": 1})
    assert c.role == "simplifier" and c.request is req
    assert c.messages == render_prompt("simplifier", req)
    assert c.response_schema == response_schema("simplifier")
    assert c.params == {"seed": 1}
    assert build_call("solver", requests()["solver"]).response_schema is None


# --- schemas ---------------------------------------------------------------------------------

GOOD = {
    "simplifier": {"tasks": ["Pick up block1."], "unresolved": [], "cannot": ""},
    "summarizer": {
        "api": {"name": "f", "signature": "f() -> None", "doc": "d", "source": "def f():\n  pass"},
        "demo": {"task": "t", "thought": "", "code": "pri.f()"},
        "reason": "",
    },
    "critic": {"accept": True, "reason": "fine"},
}


@pytest.mark.parametrize("role", ["simplifier", "summarizer", "critic"])
def test_schemas_are_valid_and_accept_good_answers(role: str) -> None:
    schema = response_schema(role)
    assert schema is not None
    jsonschema.Draft202012Validator.check_schema(schema)
    jsonschema.validate(GOOD[role], schema)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({**GOOD[role], "extra": 1}, schema)


def test_summarizer_schema_allows_nulls() -> None:
    schema = response_schema("summarizer")
    assert schema is not None
    jsonschema.validate({"api": None, "demo": None, "reason": "too specific"}, schema)


def test_schema_copies_are_independent() -> None:
    s = response_schema("critic")
    assert s is not None
    s["properties"] = {}
    assert response_schema("critic") != s


# --- parsers ---------------------------------------------------------------------------------


def test_parse_simplifier_plain_fenced_and_chatty() -> None:
    plain = json.dumps(GOOD["simplifier"])
    assert parse_simplifier(plain).tasks == ["Pick up block1."]
    fenced = f"Sure!\n```json\n{plain}\n```\nHope this helps."
    assert parse_simplifier(fenced).tasks == ["Pick up block1."]
    chatty = 'Here: {"tasks": ["  Open the gripper. ", ""], "cannot": ""} done'
    a = parse_simplifier(chatty)
    assert a.tasks == ["Open the gripper."] and a.unresolved == [] and a.cannot == ""
    c = parse_simplifier('{"tasks": [], "unresolved": ["the purple thing"], "cannot": "no such"}')
    assert c.tasks == [] and c.cannot == "no such" and c.unresolved == ["the purple thing"]


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("I would pick up the red block.", "did not answer in JSON"),
        ('{"tasks": ["Pick up', "broken"),
        ('{"tasks": "Pick up block1."}', "wrong shape"),
        ('{"tasks": [], "cannot": ""}', "at least one task"),
    ],
)
def test_parse_simplifier_errors(text: str, match: str) -> None:
    with pytest.raises(LLMMalformedResponse, match=match) as ei:
        parse_simplifier(text)
    assert ei.value.raw == text


def test_parse_solver_thought_and_code() -> None:
    a = parse_solver("Thought: grab, then open.\n```python\npri.grab('block1')\n```\nDone.")
    assert a.thought == "grab, then open."
    assert a.code == "pri.grab('block1')\n"
    # LDIP-style closing fence on the last code line, and an untagged single block
    assert parse_solver("```python\npri.gripper_ctrl('close')```").code == (
        "pri.gripper_ctrl('close')\n"
    )
    assert parse_solver("```\npri.reset_robot()\n```").code == "pri.reset_robot()\n"
    # a non-python block next to the python one is fine
    b = parse_solver("Plan:\n```text\n1. grab\n```\n```py\npri.grab('a')\n```")
    assert b.code == "pri.grab('a')\n"


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("pri.grab('block1')", "No python code block"),
        ("```python\npri.grab('block1')\n", "cut off"),
        ("```python\na()\n```\n```python\nb()\n```", "2 python blocks"),
        ("```python\n\n```", "empty"),
    ],
)
def test_parse_solver_errors(text: str, match: str) -> None:
    with pytest.raises(LLMMalformedResponse, match=match):
        parse_solver(text)


def test_parse_summarizer_builds_wire_types() -> None:
    a = parse_summarizer(json.dumps(GOOD["summarizer"]))
    assert a.api is not None and a.demo is not None
    assert a.api.name == "f" and a.api.builtin is False and a.api.source.startswith("def f():")
    assert a.demo.apis == ["f"] and a.demo.source == "summarizer"
    assert a.demo.id.startswith("demo-") and a.demo.code == "pri.f()\n"
    assert parse_summarizer(json.dumps(GOOD["summarizer"])).demo == a.demo  # stable id
    n = parse_summarizer('{"api": null, "demo": null, "reason": "too specific"}')
    assert n.api is None and n.demo is None and n.reason == "too specific"


@pytest.mark.parametrize(
    ("api", "match"),
    [
        (
            {"name": "put in mug", "signature": "s", "doc": "d", "source": "def x(): pass"},
            "identifier",
        ),
        ({"name": "f", "signature": "s", "doc": "d", "source": "def g(): pass"}, "def f"),
        ({"name": "f", "doc": "d", "source": "def f(): pass"}, "wrong shape"),
    ],
)
def test_parse_summarizer_errors(api: dict[str, str], match: str) -> None:
    with pytest.raises(LLMMalformedResponse, match=match):
        parse_summarizer(json.dumps({"api": api, "demo": None, "reason": ""}))


def test_parse_critic() -> None:
    assert parse_critic('{"accept": true, "reason": " ok "}').reason == "ok"
    assert parse_critic('```json\n{"accept": false}\n```').accept is False
    with pytest.raises(LLMMalformedResponse, match="wrong shape"):
        parse_critic('{"accept": "yes", "reason": ""}')
    with pytest.raises(LLMMalformedResponse):
        parse_critic("looks good to me")
