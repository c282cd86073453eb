"""LDIP scoring and the task-family classifier."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from triplebus.policy.scoring import (
    aggregate,
    goal_from_state,
    is_success,
    parse_goal,
    state_error,
)
from triplebus.schemas import Goal, ObjectPose, WorldState
from triplebus.services.sim import load_scene
from triplebus.services.sim.families import FAMILIES, classify_family

GOAL_POS = json.dumps(
    {
        "gripper_pos": [0.45, 0.0, 0.24],
        "gripper_state": "open",
        "red_goal": [0.5, 0.2, 0.441],
        "blue_goal": [0.4, 0.1, 0.441],
    }
)


def _state(dx: float = 0.0, gripper: str = "open") -> WorldState:
    return WorldState(
        gripper_pos=(0.45 + dx, 0.0, 0.24),
        gripper_state=gripper,  # type: ignore[arg-type]
        objects={
            "red_block": ObjectPose(position=(0.5, 0.2 + dx, 0.441)),
            "blue_block": ObjectPose(position=(0.4, 0.1, 0.441 + dx)),
            "white_mug": ObjectPose(position=(9.0, 9.0, 9.0)),  # mugs are not scored
        },
    )


def test_parse_goal_maps_goal_keys_to_object_names() -> None:
    goal = parse_goal(GOAL_POS)
    assert goal.gripper_state == "open"
    assert set(goal.objects) == {"red_block", "blue_block"}
    partial = parse_goal({"gripper_pos": [0, 0, 0], "gripper_state": "initial",
                          "block3_goal": [1, 2, 3]},
                         load_scene("partial").goal_key_to_name())  # fmt: skip
    assert partial.objects == {"block3": (1.0, 2.0, 3.0)}
    with pytest.raises(ValueError, match="gripper_state"):
        parse_goal({"gripper_pos": [0, 0, 0]})


def test_error_is_l1_sum_plus_state_penalty() -> None:
    goal = parse_goal(GOAL_POS)
    assert state_error(_state(), goal) == pytest.approx(0.0)
    assert state_error(_state(0.01), goal) == pytest.approx(0.03)
    assert state_error(_state(0.01, "close"), goal) == pytest.approx(0.08)
    assert state_error(_state(0.01), goal, norm="l2") == pytest.approx(0.03)
    diag = Goal(gripper_pos=(0.46, 0.01, 0.24), gripper_state="open", objects={})
    assert state_error(_state(), diag) == pytest.approx(0.02)
    assert state_error(_state(), diag, norm="l2") == pytest.approx(math.sqrt(2) * 0.01)
    assert is_success(0.049) and not is_success(0.05)


def test_missing_object_is_an_error() -> None:
    goal = Goal(gripper_pos=(0, 0, 0), gripper_state="open", objects={"green_block": (0, 0, 0)})
    with pytest.raises(ValueError, match="green_block"):
        state_error(_state(), goal)


def test_goal_from_state_keeps_scored_objects() -> None:
    goal = goal_from_state(_state(), ["red_block"])
    assert goal.objects == {"red_block": (0.5, 0.2, 0.441)}


def test_aggregate_sr_err_esr() -> None:
    # (executed, error, success): a task that did not execute keeps the error it was given.
    rows = [(True, 0.01, True), (True, 0.2, False), (False, 0.03, False), (True, 0.02, True)]
    s = aggregate(rows)
    assert (s.tasks, s.executed, s.successes) == (4, 3, 2)
    assert s.sr == 0.5 and s.esr == pytest.approx(2 / 3)
    assert s.err == pytest.approx((0.01 + 0.2 + 0.03 + 0.02) / 4)


@pytest.mark.parametrize(
    ("instruction", "family"),
    [
        ("Close the gripper.", "open_close_reset"),
        ("Move the gripper to the home position.", "open_close_reset"),
        ("Move the gripper 10cm to the right.", "gripper_move"),
        ("I am facing you, please move your gripper 20cm to my left.", "gripper_move"),
        ("Move the gripper 15cm over the mug that is not the color of white.", "move_to_object"),
        ("Pick up the cube that has the color of butter.", "pick_up"),
        ("Grab the blue block and place it 0.15m behind the yellow block.", "place_next_to"),
        ("Pick up the sky colored cube then put it on the middle of the red cube and green cube",
         "place_middle"),
        ("Pick up the red cube and place it on the black mug.", "put_in_mug"),
        ("Stack the yellow and blue cubes on top of the red cube in order.", "stack_on_block"),
        ("Stack the blood, sky, and grass colored blocks into the night colored mug in turn.",
         "stack_on_mug"),
        ("Move the block with the 'fiery' color 15cm to the left of the green block and then "
         "stack the yellow cube on top of the blue block.", "combined"),
    ],
)  # fmt: skip
def test_family_classifier(instruction: str, family: str) -> None:
    assert classify_family(instruction) == family
    assert family in FAMILIES


def test_families_of_a_generated_file(ldip_file: Path) -> None:
    tasks = json.loads(ldip_file.read_text())
    assert {t["family"] for t in tasks} == set(FAMILIES)
    # The generator knows each task's family; the classifier reads only the text. A combined
    # task may read as one of its clauses; every other task is classified as it was generated.
    # (LDIP1_v1's published family counts: `triplebus bench calibrate`.)
    for t in tasks:
        if t["family"] != "combined":
            assert classify_family(t["instruction"]) == t["family"], t["instruction"]
