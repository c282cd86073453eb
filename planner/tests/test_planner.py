"""The offline planner behind the `rules` backend: simplifier, solver, summarizer and critic
answers from typed requests only, read back through each role's own parser."""

from __future__ import annotations

import ast
import json
import math
import re
from pathlib import Path

import pytest
from triplebus.agents.simplifier.prompt import parse_answer as parse_simplifier
from triplebus.agents.solver.prompt import parse_answer as parse_solver
from triplebus.agents.summarizer.prompt import parse_answer as parse_summarizer
from triplebus.agents.summarizer.prompt import parse_critic_answer as parse_critic
from triplebus.llm import LLMCall, RulesBackend, RulesBackendError
from triplebus.schemas import (
    ApiDef,
    CritiqueRequest,
    Header,
    ModelConfig,
    ObjectObservation,
    SceneObservation,
    SimplifyRequest,
    SkillProposal,
    SolveRequest,
    SummarizeRequest,
)

H = Header(msg_id="test/1", sender="test", sent_ns=0, seq=1)

# The six LDIP spots (docs/ARCHITECTURE.md, scenes): observable name, colour, shape alias,
# visual, partial name,
# mass, x, y, yaw in degrees.
_BLOCKS = [
    ("red_block", "red", "square_block", "cube", "block1", 0.01, 0.53727, 0.22536, 26.1),
    ("green_block", "green", "triangle_block", "triangular prism", "block2", 0.03, 0.64933,
     -0.17199, -38.0),
    ("blue_block", "blue", "circle_block", "cylinder", "block3", 0.05, 0.37904, 0.18309, 11.5),
    ("yellow_block", "yellow", "hexagon_block", "hexagonal prism", "block4", 0.064, 0.70404,
     -0.23971, 50.3),
]  # fmt: skip
_MUGS = [("white_mug", "white", 0.76622, -0.14383, -35.3),
         ("black_mug", "black", 0.44170, -0.09788, 2.8)]  # fmt: skip
_HOME = (0.44898, -0.00145, 0.23840)


def _mugs() -> list[ObjectObservation]:
    return [
        ObjectObservation(name=n, kind="mug", color=c, position=(x, y, 0.421),
                          yaw=math.radians(yaw))
        for n, c, x, y, yaw in _MUGS
    ]  # fmt: skip


def observable_scene() -> SceneObservation:
    objs = [
        ObjectObservation(name=n, kind="block", color=c, shape=vis, aliases=[alias],
                          position=(x, y, 0.44099), yaw=math.radians(yaw))
        for n, c, alias, vis, _, _, x, y, yaw in _BLOCKS
    ]  # fmt: skip
    return SceneObservation(header=H, scene="observable", objects=[*objs, *_mugs()],
                            gripper_pos=_HOME)  # fmt: skip


def partial_scene(*, fixed_flags: bool = True) -> SceneObservation:
    objs = [
        ObjectObservation(name=p, kind="block", color="gray", shape="square",
                          position=(x, y, 0.44099), yaw=math.radians(yaw),
                          fixed=(p == "block4") if fixed_flags else None)
        for _, _, _, _, p, _, x, y, yaw in _BLOCKS
    ]  # fmt: skip
    return SceneObservation(header=H, scene="partial", objects=[*objs, *_mugs()],
                            gripper_pos=_HOME)  # fmt: skip


@pytest.fixture(scope="module")
def rules() -> RulesBackend:
    return RulesBackend()


def simplify(rules: RulesBackend, text: str, scene: SceneObservation | None = None) -> dict:
    call = LLMCall(role="simplifier", messages=[],
                   request=SimplifyRequest(header=H, instruction=text,
                                           scene=scene or observable_scene()))  # fmt: skip
    reply = rules.complete(call)
    assert reply.model == "rules-v1" and reply.backend == "rules"
    answer = parse_simplifier(reply.text)
    out = json.loads(reply.text)
    assert answer.tasks == out["tasks"]
    return out


def solve(rules: RulesBackend, tasks: list[str], scene: SceneObservation | None = None,
          **kw: object) -> tuple[str, str]:  # fmt: skip
    req = SolveRequest(header=H, instruction="", tasks=tasks, scene=scene or observable_scene(),
                       **kw)  # type: ignore[arg-type]  # fmt: skip
    answer = parse_solver(rules.complete(LLMCall(role="solver", messages=[], request=req)).text)
    ast.parse(answer.code)
    return answer.thought, answer.code.strip()


# --- simplifier ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("instruction", "tasks"),
    [
        ("Shut the claw.", ["close the gripper"]),
        ("Return to the home position.", ["reset the robot"]),
        ("Raise the claw by 12 centimetres.", ["move the gripper 0.12 m up"]),
        ("Shift the gripper 150 mm to the right and then 5 cm down.",
         ["move the gripper 0.15 m right", "move the gripper 0.05 m down"]),
        ("Move the gripper twenty centimeters forward.", ["move the gripper 0.20 m forward"]),
        ("I am facing you. Move the gripper 10 cm to my right, then 5 cm towards me.",
         ["move the gripper 0.10 m left", "move the gripper 0.05 m forward"]),
        ("The spot I mean is 5 cm to your right and 2 cm under your current position, go "
         "there.", ["move the gripper 0.05 m right and 0.02 m down"]),
        ("Bring the gripper 7 cm over the raspberry colored cube.",
         ["move the gripper 0.07 m above red_block"]),
        ("Position the gripper 12 cm behind the cup that is darker.",
         ["move the gripper 0.12 m behind black_mug"]),
        ("Pick up the block with no corners.", ["pick up blue_block"]),
        ("Fetch the cube that is second closest to the black mug.", ["pick up blue_block"]),
        ("Put the block whose interior angles sum to 180 degrees into the white mug.",
         ["put green_block in white_mug"]),
        ("Stack the block with the most corners on top of the cylinder.",
         ["stack yellow_block on blue_block"]),
        ("Place the ruby colored cube 8 cm behind the sapphire colored cube.",
         ["place red_block 0.08 m behind blue_block"]),
        ("Put the hexagon block in the coal colored mug, then put the triangle block on top "
         "of it.", ["put yellow_block in black_mug", "stack green_block on yellow_block"]),
        ("Grab the cube nearest to the white mug and drop it into the black mug.",
         ["put yellow_block in black_mug"]),
        ("Move the triangular block between the round block and the square block.",
         ["place green_block in the middle of blue_block and red_block"]),
        ("Pile the tomato, canary and frog colored blocks into the snowy mug one by one.",
         ["put red_block in white_mug", "stack yellow_block on red_block",
          "stack green_block on yellow_block"]),
        ("Take the butter colored block, then set it 0.1 m to the left of the ink colored cup.",
         ["place yellow_block 0.10 m to the left of black_mug"]),
        ("Put the blue block in the mug that is not white.", ["put blue_block in black_mug"]),
    ],
)  # fmt: skip
def test_simplifier_resolves_implicit_references(
    rules: RulesBackend, instruction: str, tasks: list[str]
) -> None:
    out = simplify(rules, instruction)
    assert out == {"tasks": tasks, "unresolved": [], "cannot": ""}


def test_simplifier_says_cannot_instead_of_guessing(rules: RulesBackend) -> None:
    out = simplify(rules, "Put the purple block in the white mug.")
    assert out["cannot"].startswith("cannot do this") and "purple" in out["cannot"]
    assert out["unresolved"] == ["put the purple block in the white mug"]
    assert out["tasks"][0].startswith("report: ")

    out = simplify(rules, "Dance a little, then open the gripper.")
    assert out["tasks"] == ["open the gripper"]
    assert out["unresolved"] == ["dance a little"] and out["cannot"]

    # Four blocks match "the block": ambiguous, so not resolved.
    out = simplify(rules, "Pick up the block.")
    assert out["unresolved"] and "matches 4 objects" in out["cannot"]


def test_simplifier_weighs_partially_observable_blocks(rules: RulesBackend) -> None:
    out = simplify(rules, "Put the heaviest movable block into the white mug.", partial_scene())
    assert out["tasks"] == [
        "sense the mass of block1, block2, block3",
        "put the heaviest of block1, block2, block3 in white_mug",
    ]
    out = simplify(rules, "Stack the lightest block on the fixed block.", partial_scene())
    assert out["tasks"][-1] == "stack the lightest of block1, block2, block3 on block4"
    # Without fixed flags nothing says which block is welded down.
    out = simplify(rules, "Put the fixed block in the black mug.",
                   partial_scene(fixed_flags=False))  # fmt: skip
    assert out["cannot"] and not out["tasks"][0].startswith("put")


def test_task_texts_parse_back_to_themselves(rules: RulesBackend) -> None:
    out = simplify(rules, "Put the sky colored block in the milk colored mug, then place the "
                   "apple colored block 10 cm to the right of the sky colored block, and "
                   "finally move the gripper 5 cm above the lemon colored block.")  # fmt: skip
    again = simplify(rules, ", then ".join(out["tasks"]))
    assert again["tasks"] == out["tasks"]


# --- solver ----------------------------------------------------------------------------------


def test_solver_follows_ldip_conventions(rules: RulesBackend) -> None:
    _, code = solve(rules, ["stack yellow_block on black_mug", "stack red_block on yellow_block"])
    assert code.splitlines() == [
        "pri.grab('yellow_block')",
        "black_pos, black_quat = pri.get_obj_pose('black_mug')",
        "target_pos = black_pos + np.array([0, 0, 0.15])",
        "pri.move(target_pos, black_quat)",
        "pri.gripper_ctrl('open')",
        "pri.grab('red_block')",
        "yellow_pos, yellow_quat = pri.get_obj_pose('yellow_block')",
        "target_pos = yellow_pos + np.array([0, 0, 0.1])",
        "pri.move(target_pos, yellow_quat)",
        "pri.gripper_ctrl('open')",
        "pri.reset_robot()",
    ]
    _, code = solve(rules, ["move the gripper 0.20 m left", "close the gripper",
                            "move the gripper 0.15 m forward"])  # fmt: skip
    assert code.splitlines() == [
        "current_pos, current_quat = pri.get_current_pose()",
        "target_pos = current_pos + np.array([0, 0.2, 0])",
        "pri.move(target_pos, current_quat)",
        "pri.gripper_ctrl('close')",
        "target_pos2 = target_pos + np.array([0.15, 0, 0])",
        "pri.move(target_pos2, current_quat)",
    ]
    _, code = solve(rules, ["place red_block 0.10 m behind white_mug"])
    assert "target_pos = white_pos + np.array([-0.1, 0, 0.1])" in code
    _, code = solve(rules, ["report: the purple block is not here"])
    assert code == "pri.say('the purple block is not here')"


def test_solver_senses_mass_for_a_weight_selection(rules: RulesBackend) -> None:
    _, code = solve(rules, ["sense the mass of block1, block2, block3",
                            "pick up the lightest of block1, block2, block3"],
                    partial_scene())  # fmt: skip
    assert code.count("pri.get_obj_mass") == 1
    assert "pri.grab(lightest_obj)" in code and code.endswith("pri.reset_robot()")


def test_solver_prefers_a_learned_api_and_drops_it_after_a_failure(rules: RulesBackend) -> None:
    learned = ApiDef(name="stack_object_on_object", signature="stack_object_on_object(top, base)",
                     doc="grab top, drop on base", source="def stack_object_on_object(top, "
                     "base):\n    pri.grab(top)\n", builtin=False)  # fmt: skip
    thought, code = solve(rules, ["stack red_block on blue_block"], apis=[learned])
    assert code.splitlines() == ["pri.stack_object_on_object('red_block', 'blue_block')",
                                 "pri.reset_robot()"]  # fmt: skip
    assert "stack_object_on_object" in thought
    _, code = solve(rules, ["stack red_block on blue_block"], apis=[learned], attempt=2,
                    previous_code=code, feedback="RuntimeError: line 1: it broke")  # fmt: skip
    assert "stack_object_on_object" not in code and "pri.grab('red_block')" in code


def test_solver_fixes_an_unknown_name_from_the_error(rules: RulesBackend) -> None:
    # A perception scene named the block differently from the simulator.
    scene = observable_scene()
    objs = [o if o.name != "red_block" else ObjectObservation(
        name="red_cube", color="red", position=o.position) for o in scene.objects]  # fmt: skip
    scene = SceneObservation(header=H, scene="observable", objects=objs, gripper_pos=_HOME)
    feedback = ("UnknownObjectError: unknown object 'red_cube'; valid names are red_block, "
                "green_block, blue_block, yellow_block, white_mug, black_mug")  # fmt: skip
    thought, code = solve(rules, ["pick up red_cube"], scene, attempt=2, feedback=feedback)
    assert "pri.grab('red_block')" in code and "red_cube -> red_block" in thought


# --- summarizer and critic -------------------------------------------------------------------


def test_summarizer_abstracts_a_parameterised_api_the_critic_accepts(
    rules: RulesBackend,
) -> None:
    tasks = ["put blue_block in black_mug", "stack red_block on blue_block"]
    _, code = solve(rules, tasks)
    req = SummarizeRequest(header=H, instruction="x", tasks=tasks, code=code)
    reply = rules.complete(LLMCall(role="summarizer", messages=[], request=req))
    answer = parse_summarizer(reply.text)
    assert answer.api is not None and answer.demo is not None
    assert answer.api.name == "stack_object_on_object"
    assert "pri.stack_object_on_object('blue_block', 'black_mug')" in answer.demo.code
    # The learned function runs against a recording fake and does what the original did.
    calls: list[str] = []

    class Pri:
        def __getattr__(self, name: str):
            return lambda *a: calls.append(f"{name}{a}") or ([0.0, 0.0, 0.0], [1, 0, 0, 0])

    import numpy as np

    ns: dict[str, object] = {"pri": Pri(), "np": np}
    exec(answer.api.source, ns)
    ns["stack_object_on_object"]("red_block", "white_mug")  # type: ignore[operator]
    assert calls[0] == "grab('red_block',)" and calls[-1] == "gripper_ctrl('open',)"

    proposal = SkillProposal(header=H, api=answer.api, demo=answer.demo)
    verdict = rules.complete(LLMCall(role="critic", messages=[], request=CritiqueRequest(
        header=H, proposal=proposal, original_code=code)))  # fmt: skip
    assert parse_critic(verdict.text).accept

    # With that API already learned there is nothing new to propose.
    req2 = SummarizeRequest(header=H, instruction="x", tasks=tasks, code=code,
                            apis=[answer.api])  # fmt: skip
    again = parse_summarizer(rules.complete(LLMCall(role="summarizer", messages=[],
                                                    request=req2)).text)  # fmt: skip
    assert again.api is None and again.reason


def test_critic_rejects_hard_coded_copies(rules: RulesBackend) -> None:
    code = "pri.grab('red_block')\npri.gripper_ctrl('open')"
    api = ApiDef(
        name="do_it",
        signature="do_it(x)",
        doc="d",
        builtin=False,
        source="def do_it(x):\n    pri.grab('red_block')\n    pri.gripper_ctrl(x)\n",
    )
    demo_code = "pri.do_it('open')"
    from triplebus.schemas import Demonstration

    proposal = SkillProposal(header=H, api=api,
                             demo=Demonstration(id="d", task="t", code=demo_code))  # fmt: skip
    req = CritiqueRequest(header=H, proposal=proposal, original_code=code)
    verdict = parse_critic(rules.complete(LLMCall(role="critic", messages=[], request=req)).text)
    assert not verdict.accept and "red_block" in verdict.reason


def test_backend_contract() -> None:
    assert RulesBackend(ModelConfig(model="rules-v1")).model == "rules-v1"
    assert RulesBackend("rules-x").model == "rules-x"
    with pytest.raises(RulesBackendError, match="typed request"):
        RulesBackend().complete(LLMCall(role="solver", messages=[]))


# --- the published suite (read in place) -----------------------------------------------------


def test_every_ldip1_instruction_gets_valid_code(rules: RulesBackend, ldip_file: Path) -> None:
    tasks_file = json.loads(ldip_file.read_text())
    scene = observable_scene()
    names = {o.name for o in scene.objects}
    understood = 0
    for t in tasks_file:
        out = simplify(rules, t["instruction"], scene)
        if out["unresolved"] or out["cannot"]:
            continue
        _, code = solve(rules, out["tasks"], scene)
        used = set(re.findall(r"(?:get_obj_pose|grab)\('(\w+)'\)", code))
        assert used <= names, (t["instruction"], code)
        understood += 1
    assert understood == len(tasks_file)


def test_solver_reports_what_the_simplifier_could_not_resolve(rules: RulesBackend) -> None:
    _, code = solve(rules, ["Open the gripper."], unresolved=["the purple thing"])
    assert code.startswith("pri.say(") and "the purple thing" in code
    assert "gripper_ctrl" not in code  # doing part of it would guess at the intent
    _, said = solve(rules, [], cannot="block4 is fixed in place")
    assert said == "pri.say('block4 is fixed in place')"
