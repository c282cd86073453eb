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
    moves: dict[str, tuple[float, float, float]], gripper: tuple[float, float, float] = HOME
) -> Goal:
    return Goal(gripper_pos=gripper, gripper_state="open", objects={**START, **moves})


def test_a_stack_plan_is_right_against_a_goal_where_the_stack_slid() -> None:
    # Red on green, then blue on red: in the goal the whole stack stands 3 cm off green's
    # start (green was pushed). Placements are judged against the references' goal positions.
    gx, gy = START["green_block"][0] + 0.03, START["green_block"][1]
    goal = _goal({"green_block": (gx, gy, Z), "red_block": (gx, gy, Z + 0.04),
                  "blue_block": (gx + 0.01, gy, Z + 0.08)})  # fmt: skip
    plan = ["Stack red_block on green_block.", "Stack blue_block on red_block."]
    s = score_plan(plan, _scene(), goal)
    assert s.right and s.moved_by_goal == ("blue_block", "red_block") and s.gripper is None
    # The wrong reference: blue into the mug, which is far from where the goal has it.
    wrong = score_plan(["Stack red_block on green_block.", "Stack blue_block on black_mug."],
                       _scene(), goal)  # fmt: skip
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
    # and the flange ends above the last object put down, at get_obj_pose's height
    assert plan.flange == pytest.approx((MUG[0], MUG[1], Z - OBJ_POSE_Z_OFFSET))


def test_gripper_plans_are_judged_by_where_the_flange_ends() -> None:
    up = (HOME[0], HOME[1] - 0.20, HOME[2] + 0.15)  # 20 cm right, then 15 cm up
    goal = _goal({}, gripper=up)
    right = ["Move the gripper 0.20 m right.", "Move the gripper 0.15 m up."]
    assert score_plan(right, _scene(), goal).right
    s = score_plan(["Move the gripper 0.20 m left.", "Move the gripper 0.15 m up."], _scene(), goal)
    assert s.objects and s.placements and s.gripper is False and not s.right
    # "of OBJECT": beside the object at the flange height get_obj_pose gives
    bx, by, bz = START["blue_block"]
    over = _goal({}, gripper=(bx, by, bz - OBJ_POSE_Z_OFFSET + 0.05))
    assert score_plan(["Move the gripper 0.05 m up of blue_block."], _scene(), over).right
    assert not score_plan(["Move the gripper 0.05 m up of red_block."], _scene(), over).right
    # a reset brings it home
    home = ["Move the gripper 0.05 m up of red_block.", "Reset the robot to its home pose."]
    assert score_plan(home, _scene(), _goal({})).right


def test_a_mass_choice_counts_only_where_the_request_is_about_weight() -> None:
    lifted = _goal({"green_block": (0.449, -0.001, Z + 0.10)})  # picked up and brought home
    plan = ["Measure the mass of red_block.", "Measure the mass of green_block.",
            "Pick up the lightest of red_block and green_block."]  # fmt: skip
    ask = "Pick up the lighter of the red and the green block."
    assert score_plan(plan, _scene(), lifted, instruction=ask).right
    # the same plan for a request about distance put a mass test where it does not belong
    near = "Pick up the block closest to the blue block."
    s = score_plan(plan, _scene(), lifted, instruction=near)
    assert not s.objects and not s.right


def test_held_unknown_and_unreadable() -> None:
    lifted = _goal({"green_block": (0.449, -0.001, Z + 0.10)})
    assert score_plan(["Pick up green_block."], _scene(), lifted).right
    # picked up but the goal has it moved along the table: a plan that never puts it down
    slid = _goal({"green_block": (0.38, 0.28, Z)})  # 10 cm left of blue
    assert not score_plan(["Pick up green_block."], _scene(), slid).placements
    assert score_plan(["Place green_block 0.10 m left of blue_block."], _scene(), slid).right
    # a name the scene does not have, a sentence in no known form
    assert not score_plan(["Pick up apple_block."], _scene(), lifted).objects
    s = score_plan(["Pick up green_block.", "Dance a little."], _scene(), lifted)
    assert s.objects and not s.forms and not s.right
    # the rules planner's lower-case forms read the same
    assert score_plan(["pick up green_block"], _scene(), lifted).right
