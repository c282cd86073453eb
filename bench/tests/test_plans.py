"""Following a simplifier's plan on a scene and judging it against a goal (`bench.plans`)."""

from __future__ import annotations

import pytest
from triplebus.bench.plans import follow_plan, score_plan
from triplebus.policy.api import OBJ_POSE_Z_OFFSET
from triplebus.policy.scoring import Goal
from triplebus.schemas import Header, ObjectObservation, SceneObservation

Z = 0.441
START = {
    "red_block": (0.50, 0.20, Z),
    "green_block": (0.65, -0.17, Z),
    "blue_block": (0.38, 0.18, Z),
}
MUG = (0.44, -0.10, 0.421)
HOME = (0.449, -0.001, 0.238)
LIFTED = (HOME[0], HOME[1], HOME[2] + OBJ_POSE_Z_OFFSET)  # a block in the hand at home


def _scene() -> SceneObservation:
    objects = [ObjectObservation(name=n, position=p) for n, p in START.items()]
    objects.append(ObjectObservation(name="black_mug", kind="mug", position=MUG, fixed=True))
    return SceneObservation(
        header=Header(msg_id="m", sender="s", sent_ns=0, seq=0),
        scene="t",
        objects=objects,
        gripper_pos=HOME,
    )


def _goal(
    moves: dict[str, tuple[float, float, float]],
    gripper: tuple[float, float, float] = HOME,
    state: str = "open",
) -> Goal:
    return Goal(gripper_pos=gripper, gripper_state=state, objects={**START, **moves})


def test_a_stack_is_judged_against_the_goal_and_in_its_order() -> None:
    # Red on green, then blue on red: in the goal the whole stack stands 3 cm off green's
    # start (green was pushed). A reference the plan never moves is taken where the goal has it.
    gx, gy = START["green_block"][0] + 0.03, START["green_block"][1]
    goal = _goal({"green_block": (gx, gy, Z), "red_block": (gx, gy, Z + 0.04),
                  "blue_block": (gx + 0.01, gy, Z + 0.08)})  # fmt: skip
    plan = ["Stack red_block on green_block.", "Stack blue_block on red_block."]
    s = score_plan(plan, _scene(), goal)
    assert s.right and s.moved_by_goal == ("blue_block", "red_block")
    # The same two stacks in the other order: blue goes where red stood, then red onto green.
    backwards = score_plan(plan[::-1], _scene(), goal)
    assert backwards.objects and not backwards.placements
    # The wrong reference: blue into the mug, far from where the goal has it.
    wrong = score_plan([plan[0], "Stack blue_block on black_mug."], _scene(), goal)
    assert wrong.objects and not wrong.placements and not wrong.right
    # One object too many (green is moved by the plan, not by the goal).
    extra = score_plan([*plan, "Place green_block 0.10 m left of black_mug."], _scene(), goal)
    assert not extra.objects and extra.moved_by_plan == ("blue_block", "green_block", "red_block")


def test_offsets_middles_and_mugs_land_where_their_words_say() -> None:
    rx, ry, _ = START["red_block"]
    plan = follow_plan(
        ["Place blue_block 0.10 m left of red_block.",
         "Place green_block in the middle of red_block and blue_block.",
         "Put red_block into black_mug."],
        _scene(),
    )  # fmt: skip
    assert plan.positions["blue_block"][:2] == pytest.approx((rx, ry + 0.10))
    # green between red (still at its start then) and blue (just placed)
    assert plan.positions["green_block"][:2] == pytest.approx((rx, ry + 0.05))
    assert plan.positions["red_block"][:2] == pytest.approx(MUG[:2])
    assert plan.moved == {"red_block", "green_block", "blue_block"} and not plan.held
    # a plan that moved objects ends at home, as the solver's programs do
    assert plan.flange == pytest.approx(HOME) and plan.gripper == "open"
    # the rules planner's spellings read the same
    rules = follow_plan(["place blue_block 0.10 m to the left of red_block"], _scene())
    assert rules.positions["blue_block"][:2] == pytest.approx((rx, ry + 0.10))
    assert not rules.unreadable


def test_an_object_in_the_hand_moves_with_the_flange_until_it_is_let_go() -> None:
    bx, by, _ = START["blue_block"]
    on_blue = _goal({"red_block": (bx, by, Z + 0.04)})
    # LDIP's own idiom: grab, go above the target, open.
    idiom = ["Pick up red_block.", "Move the gripper 0.10 m up of blue_block.", "Open the gripper."]
    assert score_plan(idiom, _scene(), on_blue).right
    # Carried 10 cm left but the goal put it 10 cm right: never let go, it ends at home.
    rx, ry, _ = START["red_block"]
    right_of = _goal({"red_block": (rx, ry - 0.10, Z)})
    carried = score_plan(
        ["Pick up red_block.", "Move the gripper 0.10 m left."], _scene(), right_of
    )
    assert carried.objects and not carried.placements
    # Let go after the move: the direction decides.
    for word, right in (("left", False), ("right", True)):
        plan = ["Pick up red_block.", f"Move the gripper 0.10 m {word}.", "Open the gripper."]
        assert score_plan(plan, _scene(), right_of).right is right, word
    # A pick-up alone brings the block home in the hand: right for a goal that has it lifted,
    # wrong for one that has it moved along the table.
    lifted = _goal({"green_block": LIFTED}, state="close")
    assert score_plan(["Pick up green_block."], _scene(), lifted).right
    slid = _goal({"green_block": (0.38, 0.28, Z)})  # 10 cm left of blue
    assert not score_plan(["Pick up green_block."], _scene(), slid).placements
    assert score_plan(["Place green_block 0.10 m left of blue_block."], _scene(), slid).right


def test_gripper_plans_are_judged_by_where_the_flange_ends_and_the_gripper_state() -> None:
    up = (HOME[0], HOME[1] - 0.20, HOME[2] + 0.15)  # 20 cm right, then 15 cm up
    goal = _goal({}, gripper=up, state="initial")
    right = ["Move the gripper 0.20 m right.", "Move the gripper 0.15 m up."]
    assert score_plan(right, _scene(), goal).right
    s = score_plan(["Move the gripper 0.20 m left.", "Move the gripper 0.15 m up."], _scene(), goal)
    assert s.objects and s.placements and s.gripper is False and not s.right
    # "of OBJECT": beside the object at the flange height get_obj_pose gives
    bx, by, bz = START["blue_block"]
    over = _goal({}, gripper=(bx, by, bz - OBJ_POSE_Z_OFFSET + 0.10), state="initial")
    assert score_plan(["Move the gripper 0.10 m up of blue_block."], _scene(), over).right
    assert score_plan(["move the gripper 0.10 m above blue_block"], _scene(), over).right
    assert not score_plan(["Move the gripper 0.10 m up of red_block."], _scene(), over).right
    # the gripper's state: open is not closed, and a plan that does nothing is not an open
    opened = _goal({}, state="open")
    assert score_plan(["Open the gripper."], _scene(), opened).right
    assert score_plan(["Close the gripper."], _scene(), opened).gripper is False
    assert score_plan([], _scene(), opened).gripper is False
    # 5 cm short of the goal's flange is wrong (the benchmark's threshold is 5 cm of L1)
    short = _goal({}, gripper=(HOME[0], HOME[1] + 0.15, HOME[2]), state="initial")
    assert score_plan(["Move the gripper 0.15 m left."], _scene(), short).right
    assert not score_plan(["Move the gripper 0.10 m left."], _scene(), short).right
    # weighing lifts the object and leaves the flange 0.10 m above it, gripper initial
    rx, ry, rz = START["red_block"]
    weighed = follow_plan(["Measure the mass of red_block."], _scene())
    assert weighed.flange == pytest.approx((rx, ry, rz - OBJ_POSE_Z_OFFSET + 0.10))
    assert weighed.gripper == "initial"


def test_a_mass_choice_is_decided_by_the_true_masses() -> None:
    lifted = _goal({"green_block": LIFTED}, state="close")
    plan = ["Measure the mass of red_block.", "Measure the mass of green_block.",
            "Pick up the lightest of red_block and green_block."]  # fmt: skip
    light_green = {"red_block": 0.3, "green_block": 0.1, "blue_block": 0.2}
    assert score_plan(plan, _scene(), lifted, masses=light_green).right
    heaviest = [*plan[:2], "Pick up the heaviest of red_block and green_block."]
    assert not score_plan(heaviest, _scene(), lifted, masses=light_green).objects
    # equal masses (or none known) decide nothing: the choice names no object
    for masses in ({"red_block": 0.01, "green_block": 0.01}, None):
        s = score_plan(plan, _scene(), lifted, masses=masses)
        assert not s.objects and not s.right


def test_unknown_names_and_unreadable_tasks() -> None:
    lifted = _goal({"green_block": LIFTED}, state="close")
    assert not score_plan(["Pick up apple_block."], _scene(), lifted).objects
    s = score_plan(["Pick up green_block.", "Dance a little."], _scene(), lifted)
    assert s.objects and not s.forms and not s.right
    assert score_plan(["pick up green_block"], _scene(), lifted).right  # lower case reads
