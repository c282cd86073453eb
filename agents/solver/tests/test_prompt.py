"""The solver's prompts (Triple-S and the baselines' versions) and the parser of its answers."""

from __future__ import annotations

import msgspec
import pytest
from role_requests import H, requests, scene
from triplebus.agents.solver.prompt import PROMPT, _offsets, parse_answer
from triplebus.llm import LLMMalformedResponse
from triplebus.llm.prompting import estimate_tokens
from triplebus.policy.api import builtin_api_defs
from triplebus.schemas import ApiDef, SolveRequest


def text(req: SolveRequest | None = None, version: str = "v1") -> str:
    r = req or requests()["solver"]
    return "\n".join(m.content for m in PROMPT.render(r, version=version))  # type: ignore[arg-type]


@pytest.mark.parametrize("version", ["v1", "v2", "v3", "cfr", "fltrnn", "voyager"])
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
    ("text", "code"),
    [
        # one block per minimal task, as Qwen2.5-Coder-1.5B wrote them: one program, in order
        (
            "1. Open.\n```python\npri.gripper_ctrl('open')\n```\n2. Up.\n```python\n"
            "pri.move_gripper_in_direction('up', 0.1)\n```",
            "pri.gripper_ctrl('open')\npri.move_gripper_in_direction('up', 0.1)\n",
        ),
        # a final block restating the earlier ones is taken alone
        (
            "```python\npri.grab('a')\n```\nAll together:\n```python\npri.grab('a')\n"
            "pri.reset_robot()\n```",
            "pri.grab('a')\npri.reset_robot()\n",
        ),
        # the same block twice is said once
        ("```python\npri.grab('a')\n```\n```python\npri.grab('a')\n```", "pri.grab('a')\n"),
        # a closing fence missing (or eaten by a stop sequence) after complete code
        ("Plan.\n```python\npri.grab('block1')\npri.reset_robot()\n", None),
        # no fence at all, but a program
        ("pri.grab('block1')\npri.reset_robot()", None),
        # the main guard small models add out of habit
        (
            "```python\ndef main():\n    pri.grab('a')\n\nif __name__ == '__main__':\n"
            "    main()\n```",
            "def main():\n    pri.grab('a')\n\nmain()\n",
        ),
    ],
)
def test_parse_what_small_models_write(text: str, code: str | None) -> None:
    expected = code or "pri.grab('block1')\npri.reset_robot()\n"
    assert parse_answer(text).code == expected


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("I would grab the red block and then open the gripper.", "No python code"),
        ("```python\npri.grab('block1')\nfor x in (", "cut off"),
        ("```python\n\n```", "empty"),
    ],
)
def test_parse_errors(text: str, match: str) -> None:
    with pytest.raises(LLMMalformedResponse, match=match):
        parse_answer(text)


def test_unresolved_parts_and_the_reason_are_shown_beside_the_tasks() -> None:
    base = SolveRequest(header=H, instruction="x", tasks=["Pick up block1."], scene=scene())
    assert "Not resolved" not in text(base)
    t = text(
        SolveRequest(
            header=H,
            instruction="x",
            tasks=["Pick up block1."],
            scene=scene(),
            unresolved=["the purple thing"],
            cannot="no object is purple",
        )
    )
    assert "1. Pick up block1.\nNot resolved to any object in the scene" in t
    assert "- the purple thing" in t and "Not all of the request can be done: no object" in t
    nothing = text(
        SolveRequest(header=H, instruction="x", tasks=[], scene=scene(), cannot="block4 is fixed")
    )
    assert "(none: the request cannot be done as asked: block4 is fixed" in nothing
    assert "pri.say" in nothing


def test_a_small_context_drops_the_least_similar_demonstrations_then_api_sources() -> None:
    full = requests()["solver"]
    assert isinstance(full, SolveRequest)
    demos = [
        msgspec.structs.replace(full.demos[0], id=f"d{i}", task=f"Task {i}.") for i in range(3)
    ]
    req = msgspec.structs.replace(full, demos=demos)
    size = estimate_tokens(PROMPT.render(req))
    no_demo = msgspec.structs.replace(req, demos=[])
    fitted = PROMPT.fitted_call(req, context_tokens=size + 100 - 1, max_tokens=100).request
    assert isinstance(fitted, SolveRequest) and [d.id for d in fitted.demos] == ["d0", "d1"]
    bare = PROMPT.fitted_call(
        req, context_tokens=estimate_tokens(PROMPT.render(no_demo)) + 99, max_tokens=100
    ).request
    assert isinstance(bare, SolveRequest) and bare.demos == []
    assert [a.source for a in bare.apis] == [""] and bare.apis[0].signature  # still callable


def test_the_answer_says_how_the_code_was_written() -> None:
    assert parse_answer("```python\npri.grab('a')\n```").form == "block"
    assert parse_answer("```python\na()\n```\n```python\nb()\n```").form == "blocks"
    assert parse_answer("Plan.\n```python\npri.grab('a')\n").form == "unclosed"
    assert parse_answer("pri.grab('a')").form == "bare"


def test_task_lines_copied_into_the_code_become_comments() -> None:
    # Qwen2.5-Coder-1.5B's answer to the handcrafted solver request (tests/role_requests.py)
    qwen = (
        "The problem was that the object 'block9' does not exist in the scene. The correct "
        "object to use is 'block1'. Here's the corrected program:\n\n```python\n"
        "def put_into_mug(obj, mug):\n    pri.grab(obj)\n    pri.gripper_ctrl('open')\n\n"
        "# Minimal tasks (do them in this order):\n1. Pick up block1.\n"
        "2. Put block1 into black_mug.\n\n# Corrected code:\nput_into_mug('block1', 'black_mug')"
        "\n```\n\nThis program will correctly pick up the block and put it into the black mug."
    )
    a = parse_answer(qwen)
    assert "# 1. Pick up block1.\n# 2. Put block1 into black_mug." in a.code
    assert a.repairs == ["numbered task lines made comments"] and a.form == "block"
    assert a.thought.startswith("The problem was")
    assert "correctly pick up" not in a.code


@pytest.mark.parametrize(
    "text",
    [
        "# First pri.grab('block1'), then open the gripper.",
        '"""I would call pri.grab on block1."""',
        "pri.grab",
        "x = " + "-" * 3000 + "1",  # deep enough to make Python's parser give up
    ],
)
def test_prose_or_degenerate_text_is_not_taken_for_a_program(text: str) -> None:
    with pytest.raises(LLMMalformedResponse):
        parse_answer(text)


def test_blocks_are_only_merged_into_the_last_when_it_holds_them_line_for_line() -> None:
    loop = "```python\nfor n in ('a', 'b'):\n    pri.a(n)\n```\n```python\npri.a('c')\n```"
    assert parse_answer(loop).code == "for n in ('a', 'b'):\n    pri.a(n)\npri.a('c')\n"
    two = (
        "```python\npri.grab('x')\npri.gripper_ctrl('open')\n```\n"
        "```python\npri.gripper_ctrl('open')\n```"
    )
    assert parse_answer(two).code.count("gripper_ctrl('open')") == 2
    # untagged output beside the code, and an untagged tail after it, are not code
    out = "```python\npri.grab('block1')\n```\nOutput:\n```\nblock1 grabbed\n```\n```\nDone"
    assert parse_answer(out).code == "pri.grab('block1')\n"


@pytest.mark.parametrize(
    ("task", "expected"),
    [
        ("Move the gripper 0.10 m backward.", ["0.10 m backward = np.array([-0.10, 0.0, 0.0])"]),
        ("Move the gripper 0.2 m left.", ["0.2 m left = np.array([0.0, 0.20, 0.0])"]),
        ("Move the gripper 0.05 m right.", ["0.05 m right = np.array([0.0, -0.05, 0.0])"]),
        ("Move the gripper 0.3 m forwards.", ["0.3 m forwards = np.array([0.30, 0.0, 0.0])"]),
        ("Move the gripper 0.15 m downward.", ["0.15 m downward = np.array([0.0, 0.0, -0.15])"]),
        (
            "Place red_block 0.10 m left of blue_block, 0.05 m up.",
            [
                "0.10 m left = np.array([0.0, 0.10, 0.0])",
                "0.05 m up = np.array([0.0, 0.0, 0.05])",
            ],
        ),
        (
            "Move the gripper 0.2 m to your right.",
            ["0.2 m to your right = np.array([0.0, -0.20, 0.0])"],
        ),
        ("Move the gripper 0.1 m to the left.", ["0.1 m to the left = np.array([0.0, 0.10, 0.0])"]),
        (
            "Move the gripper to 0.10 m above blue_block.",
            ["0.10 m above = np.array([0.0, 0.0, 0.10])"],
        ),
        ("Move the gripper 0.1 m to my left.", []),  # a person's frame: not the robot's to guess
        ("Pick up red_block.", []),
        ("Move the gripper left a bit.", []),  # no distance: nothing to spell out
    ],
)
def test_v2_spells_out_each_distance_as_a_robot_frame_offset(
    task: str, expected: list[str]
) -> None:
    assert _offsets(task) == expected


def test_v2_puts_the_apis_in_the_system_message_and_offsets_on_the_tasks() -> None:
    req = SolveRequest(
        header=H,
        instruction="x",
        tasks=["Pick up red_block.", "Move the gripper 0.10 m backward."],
        scene=scene(),
    )
    system, user = PROMPT.render(req, version="v2")
    assert "pri.get_current_pose()" in system.content  # what every episode shares comes first
    assert "pri.get_current_pose()" not in user.content
    assert "1. Pick up red_block.\n" in user.content
    assert (
        "2. Move the gripper 0.10 m backward.  [offset: 0.10 m backward = "
        "np.array([-0.10, 0.0, 0.0])]" in user.content
    )
    # v1 renders the same request without them
    v1_user = PROMPT.render(req, version="v1")[1].content
    assert v1_user.endswith("2. Move the gripper 0.10 m backward.") and "[offset" not in v1_user
