"""The solver's prompts (Triple-S and the baselines' versions) and the parser of its answers."""

from __future__ import annotations

import pytest
from role_requests import H, requests, scene
from triplebus.agents.solver.prompt import PROMPT, parse_answer
from triplebus.llm import LLMMalformedResponse
from triplebus.policy.api import builtin_api_defs
from triplebus.schemas import ApiDef, SolveRequest


def text(req: SolveRequest | None = None, version: str = "v1") -> str:
    r = req or requests()["solver"]
    return "\n".join(m.content for m in PROMPT.render(r, version=version))  # type: ignore[arg-type]


@pytest.mark.parametrize("version", ["v1", "cfr", "fltrnn", "voyager"])
def test_every_version_renders_system_then_user(version: str) -> None:
    messages = PROMPT.render(requests()["solver"], version=version)  # type: ignore[arg-type]
    assert [m.role for m in messages] == ["system", "user"]
    body = "".join(m.content for m in messages)
    assert "{{" not in body and "\n\n\n" not in body
    assert PROMPT.version_label(version).startswith(f"solver.{version}+")


def test_prompt_has_apis_demos_tasks_and_feedback() -> None:
    t = text()
    for api in builtin_api_defs(include_encapsulated=False):
        assert f"pri.{api.signature}" in t and api.doc in t
    assert "pri.put_into_mug(obj: str, mug: str) -> None" in t
    assert "def put_into_mug(obj, mug):" in t  # learned API with its source
    assert "Demonstration 1. Task: Put block2 into white_mug." in t
    assert "Thought: Grab it, move above the mug, open." in t
    assert "pri.grab('block2')\npri.gripper_ctrl('open')\n```" in t  # fence normalised
    assert "1. Pick up block1.\n2. Put block1 into black_mug." in t
    assert "previous attempt (attempt 1) failed" in t
    assert "pri.grab('block9')" in t and "unknown object 'block9'" in t


def test_without_demos_or_feedback_there_are_no_empty_sections() -> None:
    t = text(SolveRequest(header=H, instruction="Open the gripper", tasks=[], scene=scene()))
    assert "Demonstrations" not in t and "previous attempt" not in t
    assert "Learned APIs, built from" not in t


def test_a_request_api_overrides_the_builtin_of_that_name() -> None:
    better = ApiDef(name="grab", signature="grab(name: str) -> None", doc="CUSTOM GRAB DOC")
    t = text(SolveRequest(header=H, instruction="x", tasks=["x"], scene=scene(), apis=[better]))
    assert "CUSTOM GRAB DOC" in t and t.count("pri.grab(name: str)") == 1


def test_the_answer_is_code_not_json() -> None:
    assert PROMPT.response_schema() is None
    assert PROMPT.call(requests()["solver"]).response_schema is None  # type: ignore[arg-type]


def test_parse_thought_and_code() -> None:
    a = parse_answer("Thought: grab, then open.\n```python\npri.grab('block1')\n```\nDone.")
    assert a.thought == "grab, then open." and a.code == "pri.grab('block1')\n"
    # LDIP-style closing fence on the last code line, and an untagged single block
    assert parse_answer("```python\npri.gripper_ctrl('close')```").code == (
        "pri.gripper_ctrl('close')\n"
    )
    assert parse_answer("```\npri.reset_robot()\n```").code == "pri.reset_robot()\n"
    # a non-python block next to the python one is fine
    b = parse_answer("Plan:\n```text\n1. grab\n```\n```py\npri.grab('a')\n```")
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
def test_parse_errors(text: str, match: str) -> None:
    with pytest.raises(LLMMalformedResponse, match=match):
        parse_answer(text)
