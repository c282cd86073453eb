"""The simplifier's prompt and the parser of its answers."""

from __future__ import annotations

import json

import jsonschema
import pytest
from role_requests import H, requests, scene
from triplebus.agents.simplifier.prompt import PROMPT, parse_answer
from triplebus.llm import LLMConfigError, LLMMalformedResponse
from triplebus.schemas import SimplifyRequest

GOOD = {"tasks": ["Pick up block1."], "unresolved": [], "cannot": ""}


def text() -> str:
    return "\n".join(m.content for m in PROMPT.render(requests()["simplifier"]))


def test_renders_system_then_user_deterministically() -> None:
    messages = PROMPT.render(requests()["simplifier"])
    assert [m.role for m in messages] == ["system", "user"]
    assert all(m.content.strip() for m in messages)
    assert "{{" not in "".join(m.content for m in messages)
    assert messages == PROMPT.render(requests()["simplifier"])


def test_scene_lists_names_aliases_rounded_positions_fixed_mass_and_notes() -> None:
    t = text()
    assert "Put the heaviest movable block in the night mug" in t
    assert "- block1: block; colour grey; shape cube; also called first_block" in t
    assert "at (0.537, 0.225, 0.441)" in t  # millimetres, not raw floats
    assert "yaw +26 deg" in t
    assert "mass 0.010 kg" in t and "movable" in t
    assert "block4" in t and "fixed in place" in t
    assert "black_mug: mug; colour black" in t
    assert "Masses not listed are unknown" in t
    assert "Note: block4 is welded to the table" in t
    assert '"tasks"' in t and '"unresolved"' in t and '"cannot"' in t


def test_sub_millimetre_noise_does_not_change_the_prompt() -> None:
    a = PROMPT.render(SimplifyRequest(header=H, instruction="x", scene=scene()))
    b = PROMPT.render(SimplifyRequest(header=H, instruction="x", scene=scene(jitter=1e-5)))
    assert a == b


def test_placeholders_in_values_are_not_expanded() -> None:
    req = SimplifyRequest(header=H, instruction="say {{scene}} literally", scene=scene())
    assert "say {{scene}} literally" in PROMPT.render(req)[1].content


def test_errors_are_typed() -> None:
    with pytest.raises(LLMConfigError, match="wrong request"):
        PROMPT.render(requests()["solver"])  # type: ignore[arg-type]
    with pytest.raises(LLMConfigError, match="not found"):
        PROMPT.render(requests()["simplifier"], version="v99")


def test_call_attaches_request_and_schema() -> None:
    req = requests()["simplifier"]
    c = PROMPT.call(req, params={"seed": 1})
    assert c.role == "simplifier" and c.request is req
    assert c.messages == PROMPT.render(req)
    assert c.response_schema == PROMPT.response_schema() and c.params == {"seed": 1}


def test_schema_is_valid_and_strict() -> None:
    schema = PROMPT.response_schema()
    assert schema is not None
    jsonschema.Draft202012Validator.check_schema(schema)
    jsonschema.validate(GOOD, schema)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({**GOOD, "extra": 1}, schema)


def test_parse_plain_fenced_and_chatty() -> None:
    plain = json.dumps(GOOD)
    assert parse_answer(plain).tasks == ["Pick up block1."]
    assert parse_answer(f"Sure!\n```json\n{plain}\n```\nHope this helps.").tasks == [
        "Pick up block1."
    ]
    a = parse_answer('Here: {"tasks": ["  Open the gripper. ", ""], "cannot": ""} done')
    assert a.tasks == ["Open the gripper."] and a.unresolved == [] and a.cannot == ""
    c = parse_answer('{"tasks": [], "unresolved": ["the purple thing"], "cannot": "no such"}')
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
def test_parse_errors_keep_the_raw_answer(text: str, match: str) -> None:
    with pytest.raises(LLMMalformedResponse, match=match) as ei:
        parse_answer(text)
    assert ei.value.raw == text


def test_v2_examples_are_answers_the_parser_and_schema_accept() -> None:
    """What the worked examples teach is exactly the answer format the role takes."""
    system, user = PROMPT.render(requests()["simplifier"], version="v2")
    answers = [line for line in system.content.splitlines() if line.startswith('{"tasks"')]
    assert len(answers) == 7  # the format line and six examples
    schema = PROMPT.response_schema()
    for line in answers[1:]:
        jsonschema.validate(json.loads(line), schema)
        assert parse_answer(line).tasks or parse_answer(line).cannot
    assert "Examples" not in user.content  # all of it before the scene, for the prompt cache
