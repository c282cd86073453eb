"""The simplifier's prompt and the parser of its answers."""

from __future__ import annotations

import json
import re

import jsonschema
import pytest
from role_requests import H, requests, scene
from triplebus.agents.simplifier.prompt import PROMPT, parse_answer, task_pattern
from triplebus.llm import LLMConfigError, LLMMalformedResponse
from triplebus.schemas import ObjectObservation, SceneObservation, SimplifyRequest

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


# --- v3: the answer schema admits only the templated forms with the scene's names --------


def _scene_of(names: list[str]) -> SceneObservation:
    return SceneObservation(
        header=H,
        scene="observable",
        objects=[
            ObjectObservation(
                name=n, kind="mug" if n.endswith("_mug") else "block", position=(0.5, 0.0, 0.44)
            )
            for n in names
        ],
    )


def _matches(task: str, s: SceneObservation, version: str = "v3") -> bool:
    return re.fullmatch(task_pattern(s, version), task) is not None


@pytest.mark.parametrize(("version", "tasks"), [("v3", 10), ("v4", 12)])
def test_examples_use_only_the_forms_and_names_the_schema_admits(version: str, tasks: int) -> None:
    """Each worked example, in a scene of the objects it names, passes its own grammar."""
    checked = 0
    for names, line in _worked_examples(version):
        answer = json.loads(line)
        jsonschema.validate(answer, _v3_schema(_scene_of(names), version))
        checked += len(answer["tasks"])
    assert checked == tasks


def _worked_examples(version: str) -> list[tuple[list[str], str]]:
    """Each worked example's answer line, with the scene names its example lists (none for a
    gripper move: each example names its own scene)."""
    system, _ = PROMPT.render(requests()["simplifier"], version=version)
    out: list[tuple[list[str], str]] = []
    names: list[str] = []
    for line in system.content.split("Examples (", 1)[1].splitlines():
        if line.startswith("Scene objects:"):
            names = re.findall(r"\b([a-z]+_(?:block|mug))\b", line.split("Request:")[0])
        if line.startswith('{"'):
            out.append((names, line))
            names = []
    return out


def _v3_schema(s: SceneObservation, version: str = "v3") -> dict[str, object]:
    schema = PROMPT.response_schema(
        SimplifyRequest(header=H, instruction="x", scene=s), version=version
    )
    assert schema is not None
    return schema


@pytest.mark.parametrize(
    "task",
    [
        "Open the gripper.",
        "Reset the robot to its home pose.",
        "Move the gripper 0.12 m left.",
        "Move the gripper to 0.05 m up of block1.",
        "Pick up block1.",
        "Place block1 0.10 m forward of black_mug.",
        "Stack block1 on block4.",
        "Put block1 into black_mug.",
        "Place block1 in the middle of block4 and black_mug.",
        "Measure the mass of block1.",
        "Pick up the lightest of block1, block4 and black_mug.",
        "Stack the heaviest of block1 and block4 on black_mug.",
        "Say: I cannot move block4, it is fixed to the table.",
    ],
)
def test_v3_admits_each_form_with_scene_names(task: str) -> None:
    assert _matches(task, scene())


@pytest.mark.parametrize(
    ("task", "why"),
    [
        ("Pick up apple_block.", "a name the scene does not have"),
        ("Stack yellow_block on block1.", "a name the scene does not have"),
        ("Pick up the block that has the same color as a sunflower.", "a description"),
        ("Place block1 on black_mug.", "not one of the forms"),
        ("pick up block1.", "not one of the forms"),
        ("Put block1 into block4.", "only mugs go after 'into'"),
        ("Move the gripper 0.2 m right.", "two decimals"),
        ("Move the gripper 0.10 m sideways.", "not a direction"),
        ('Say: "quoted".', "a quote inside the JSON string"),
        ("Pick up block1. Then open the gripper.", "two tasks in one"),
    ],
)
def test_v3_refuses_what_small_models_wrote(task: str, why: str) -> None:
    assert not _matches(task, scene()), why


def test_v3_schema_carries_the_pattern_and_other_versions_keep_the_plain_one() -> None:
    req = requests()["simplifier"]
    v3 = PROMPT.call(req, version="v3").response_schema
    assert v3 is not None
    jsonschema.Draft202012Validator.check_schema(v3)
    assert v3["properties"]["tasks"]["items"]["pattern"] == task_pattern(req.scene)
    jsonschema.validate({**GOOD, "tasks": ["Pick up block1."]}, v3)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({**GOOD, "tasks": ["Pick up block2."]}, v3)
    for version in ("v1", "v2"):
        assert PROMPT.call(req, version=version).response_schema == PROMPT.response_schema()


@pytest.mark.parametrize(
    "task",
    [
        "Move the gripper 0.10 m left of black_mug.",
        "Place block1 on block4.",
        "Place the lightest of block1 and block4 on black_mug.",
        "Place block1 into black_mug.",
        "Stack block1 on block4.",
        "Put block1 into black_mug.",
        "Place block1 0.10 m forward of black_mug.",
        "Move the gripper 0.12 m left.",
    ],
)
def test_v4_admits_the_forms_that_begin_like_the_request(task: str) -> None:
    assert _matches(task, scene(), "v4")


@pytest.mark.parametrize(
    ("task", "why"),
    [
        ("Move the gripper to 0.05 m up of block1.", "v3's relative move, which v4 replaced"),
        ("Place block1 into block4.", "only mugs go after 'into'"),
        ("Place apple_block on block1.", "a name the scene does not have"),
        ("Place block1 on.", "no reference"),
    ],
)
def test_v4_refuses(task: str, why: str) -> None:
    assert not _matches(task, scene(), "v4"), why


def test_v4_forms_were_not_in_v3() -> None:
    """A recorded v3 run replays unchanged: its grammar is the one it was recorded with."""
    assert not _matches("Place block1 on block4.", scene(), "v3")
    assert not _matches("Move the gripper 0.10 m left of black_mug.", scene(), "v3")
    with pytest.raises(ValueError, match="no task grammar"):
        task_pattern(scene(), "v2")


def test_v3_without_objects_admits_only_gripper_tasks() -> None:
    empty = _scene_of([])
    assert _matches("Close the gripper.", empty)
    assert not _matches("Pick up block1.", empty)
    jsonschema.Draft202012Validator.check_schema(_v3_schema(empty))


# --- v5: v4's forms after a list of the objects the request speaks of ---------------------


def _coloured(names: list[str]) -> SceneObservation:
    """A scene of these objects, each the colour its name begins with (`red_block`: red)."""
    return SceneObservation(
        header=H,
        scene="observable",
        objects=[
            ObjectObservation(name=n, kind="mug" if n.endswith("_mug") else "block",
                              color=n.split("_")[0], shape="square", position=(0.5, 0.0, 0.44))
            for n in names
        ],
    )  # fmt: skip


def test_v5_examples_pass_v5_grammar_and_say_what_each_object_means() -> None:
    tasks = objects = 0
    for names, line in _worked_examples("v5"):
        answer = json.loads(line)
        jsonschema.validate(answer, _v3_schema(_coloured(names), "v5"))
        assert parse_answer(line).tasks == answer["tasks"]  # the objects are the model's
        tasks, objects = tasks + len(answer["tasks"]), objects + len(answer["objects"])
        # every name a task uses is one the objects list gave first
        listed = {o["name"] for o in answer["objects"]}
        used = {n for t in answer["tasks"] for n in re.findall(r"\b\w+_(?:block|mug)\b", t)}
        assert used <= listed, line
    assert (tasks, objects) == (12, 11)


def test_v5_objects_take_only_the_scene_names_colours_and_shapes() -> None:
    schema = _v3_schema(_coloured(["red_block", "black_mug"]), "v5")
    ok = {"objects": [{"words": "the apple coloured cube", "means": "red", "name": "red_block"},
                      {"words": "the one on the left", "means": "relation", "name": "red_block"}],
          "tasks": ["Put red_block into black_mug."], "unresolved": [], "cannot": ""}  # fmt: skip
    jsonschema.validate(ok, schema)
    assert list(schema["properties"]) == ["objects", "tasks", "unresolved", "cannot"]  # in order
    for bad in (
        {"words": "x", "means": "purple", "name": "red_block"},  # a colour the scene lacks
        {"words": "x", "means": "red", "name": "apple_block"},  # a name the scene lacks
        {"words": "x" * 81, "means": "red", "name": "red_block"},  # words past the bound
        {"words": "x", "name": "red_block"},  # no meaning
    ):
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate({**ok, "objects": [bad]}, schema)
    # The task forms are v4's; a scene with no object admits an empty list only.
    assert task_pattern(scene(), "v5") == task_pattern(scene(), "v4")
    empty = _v3_schema(_coloured([]), "v5")
    jsonschema.validate({**ok, "objects": [], "tasks": ["Open the gripper."]}, empty)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({**ok, "tasks": ["Open the gripper."]}, empty)


# --- v6: v5 with words from neither the benchmark nor the generator's vocabularies ---------


def test_v6_examples_pass_v6_grammar_and_name_only_listed_or_measured_objects() -> None:
    tasks = objects = by_mass = 0
    for names, line in _worked_examples("v6"):
        answer = json.loads(line)
        jsonschema.validate(answer, _v3_schema(_coloured(names), "v6"))
        assert parse_answer(line).tasks == answer["tasks"]
        tasks, objects = tasks + len(answer["tasks"]), objects + len(answer["objects"])
        by_mass += sum(1 for o in answer["objects"] if o["name"] == "by mass")
        listed = {o["name"] for o in answer["objects"]}
        measured = {
            t.removeprefix("Measure the mass of ").rstrip(".")
            for t in answer["tasks"]
            if t.startswith("Measure the mass of ")
        }
        used = {n for t in answer["tasks"] for n in re.findall(r"\b\w+_(?:block|mug)\b", t)}
        assert used <= listed | measured, line
    assert (tasks, objects, by_mass) == (15, 12, 1)
    # "by mass" is v6's alone
    v5 = _v3_schema(_coloured(["red_block"]), "v5")["properties"]["objects"]["items"]
    assert "by mass" not in v5["properties"]["name"]["enum"]
