"""Scenes as data and the `pri` robot API on real pybullet (DIRECT)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from triplebus.services.sim import (
    ApiUsageError,
    RobotAPI,
    SimWorld,
    UnknownObjectError,
    UnknownSceneError,
    UnreachableError,
    load_scene,
    scene_names,
)

HOME = (0.44898, -0.00145, 0.23840)


def test_scene_files_hold_the_ldip_layout() -> None:
    assert {"observable", "partial"} <= set(scene_names())
    obs = load_scene("observable")
    red = obs.resolve("square_block")
    assert red.name == "red_block"
    assert red.position[:2] == (0.53727, 0.22536)
    assert math.degrees(red.yaw) == pytest.approx(26.1)
    part = load_scene("partial")
    assert [o.mass for o in part.blocks] == [0.01, 0.03, 0.05, 0.064]
    assert [o.fixed for o in part.blocks] == [False, False, False, True]


def test_unknown_names_list_the_valid_ones() -> None:
    with pytest.raises(UnknownObjectError, match=r"valid names are: .*hexagon_block"):
        load_scene("observable").resolve("purple_block")
    with pytest.raises(UnknownSceneError, match="observable"):
        load_scene("nowhere")


def test_randomized_layout_is_seeded_and_spread() -> None:
    spec = load_scene("observable")
    a, b, c = spec.randomized(1), spec.randomized(1), spec.randomized(2)
    assert a == b and a != c
    xy = [o.position[:2] for o in a.objects]
    gaps = [math.dist(p, q) for i, p in enumerate(xy) for q in xy[i + 1 :]]
    assert min(gaps) >= 0.09


def test_home_pose_and_initial_state(world: SimWorld) -> None:
    world.reset()
    pos, quat = RobotAPI(world).get_current_pose()
    assert np.allclose(pos, HOME, atol=1e-3)
    assert np.allclose(quat, [1, 0, 0, 0], atol=1e-3)
    state = world.world_state()
    assert state.gripper_state == "initial"
    assert state.objects["red_block"].position[2] == pytest.approx(0.44099, abs=5e-4)


def test_get_obj_pose_is_the_flange_target(world: SimWorld) -> None:
    world.reset()
    pos, quat = RobotAPI(world).get_obj_pose("circle_block")
    assert isinstance(pos, np.ndarray) and isinstance(quat, np.ndarray)
    assert pos == pytest.approx([0.37904, 0.18309, 0.44099 - 0.31], abs=1e-3)
    yaw = 2 * math.atan2(quat[3], quat[0])
    assert math.degrees(yaw) == pytest.approx(11.5, abs=0.1)
    assert quat[1] == quat[2] == 0.0


def test_move_reaches_the_target_and_keeps_orientation(world: SimWorld) -> None:
    world.reset()
    pri = RobotAPI(world)
    pos, quat = pri.get_current_pose()
    pri.move(pos + np.array([0.05, 0.1, -0.05]), quat)
    new_pos, new_quat = pri.get_current_pose()
    assert np.abs(new_pos - (pos + np.array([0.05, 0.1, -0.05]))).sum() < 0.005
    assert abs(float(np.dot(new_quat, quat))) > 0.999
    assert world.sim_time > 0


def test_grab_lifts_the_block_by_friction_and_open_drops_it(world: SimWorld) -> None:
    world.reset()
    pri = RobotAPI(world)
    pri.grab("red_block")
    held = world.world_state()
    assert held.gripper_state == "close"
    assert held.objects["red_block"].position[2] > 0.52
    pri.reset_robot()
    pri.gripper_ctrl("open")
    dropped = world.world_state()
    assert dropped.gripper_state == "open"
    assert dropped.objects["red_block"].position[2] == pytest.approx(0.441, abs=0.003)
    assert pri.calls[0] == "grab('red_block')"


def test_stacking_and_mug_drops(world: SimWorld) -> None:
    world.reset()
    pri = RobotAPI(world)
    pri.stack_object_on_object("blue_block", "green_block")
    pri.stack_object_on_object("hexagon_block", "black_mug")
    s = world.world_state().objects
    green = s["green_block"].position
    blue = s["blue_block"].position
    assert blue[2] == pytest.approx(green[2] + 0.04, abs=0.004)
    assert math.dist(blue[:2], green[:2]) < 0.01
    mug = load_scene("observable").resolve("black_mug").position
    # Mugs do not collide: the block fell through onto the table at the mug's x, y.
    assert s["yellow_block"].position[2] == pytest.approx(0.441, abs=0.003)
    assert math.dist(s["yellow_block"].position[:2], mug[:2]) < 0.01


def test_relative_and_learned_style_apis(world: SimWorld) -> None:
    world.reset()
    pri = RobotAPI(world)
    pri.move_gripper_orientation("left", 0.1)
    pos, _ = pri.get_current_pose()
    assert pos[1] == pytest.approx(HOME[1] + 0.1, abs=0.003)
    pri.pick_and_place_next_to("yellow_block", "red_block", "behind", 0.1)
    red = world.world_state().objects["red_block"].position
    yellow = world.world_state().objects["yellow_block"].position
    assert yellow[0] == pytest.approx(red[0] - 0.1, abs=0.01)
    assert yellow[1] == pytest.approx(red[1], abs=0.01)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda p: p.move([0.4, 0, 0.2]), r"expected pri.move\(position, quaternion\)"),
        (lambda p: p.move([0.4, 0], [1, 0, 0, 0]), "position must be 3"),
        (lambda p: p.move([0.4, 0, 0.2], [0, 0, 0, 0]), "norm 0"),
        (lambda p: p.gripper_ctrl("half"), "'open' or 'close'"),
        (lambda p: p.grab(3), "must be a str"),
        (lambda p: p.move_gripper_orientation("sideways", 0.1), "unknown direction"),
        (lambda p: p.move_gripper_orientation("left", "far"), "distance must be a number"),
        (lambda p: p.get_current_pose(1), "get_current_pose"),
        (lambda p: p.stack_object_on_object("red_block", "square_block"), "on itself"),
    ],
)
def test_misuse_raises_typed_errors_naming_the_signature(world: SimWorld, call, match) -> None:  # type: ignore[no-untyped-def]
    world.reset()
    with pytest.raises(ApiUsageError, match=match):
        call(RobotAPI(world))


def test_unknown_object_and_unreachable(world: SimWorld) -> None:
    world.reset()
    pri = RobotAPI(world)
    with pytest.raises(UnknownObjectError, match="white_mug"):
        pri.grab("pink_block")
    before = world.joints()
    with pytest.raises(UnreachableError):
        pri.move([2.0, 0.0, 0.3], [1, 0, 0, 0])
    with pytest.raises(UnreachableError, match="into the table"):
        pri.move([0.5, 0.0, -0.2], [1, 0, 0, 0])
    assert world.joints() == before  # refused before any motion


def test_reset_is_exact_whatever_ran_before(world: SimWorld) -> None:
    def run() -> tuple[float, ...]:
        world.reset()
        RobotAPI(world).stack_object_on_object("red_block", "blue_block")
        s = world.world_state()
        return (*s.gripper_pos, *s.objects["red_block"].position)

    first = run()
    world.reset()
    RobotAPI(world).grab("yellow_block")
    assert run() == first


def test_partial_scene_mass_sensing(partial_world: SimWorld) -> None:
    partial_world.reset()
    pri = RobotAPI(partial_world)
    start = partial_world.world_state().objects["block2"].position
    assert pri.get_obj_mass("block2") == pytest.approx(0.03)
    assert partial_world.gripper_state == "initial"
    end = partial_world.world_state().objects["block2"].position
    assert math.dist(start, end) < 0.02  # put back where it was, up to small displacements
    assert pri.get_obj_mass("block4") == pytest.approx(0.064)
    pri.grab("block4")  # welded: it stays on the table
    assert partial_world.world_state().objects["block4"].position[2] == pytest.approx(
        0.441, abs=0.002
    )


def test_randomized_reset_moves_objects(world: SimWorld) -> None:
    world.reset(layout_seed=7)
    spec = load_scene("observable").randomized(7)
    pos, _ = world.object_world_pose("red_block")
    assert pos[:2] == pytest.approx(spec.resolve("red_block").position[:2], abs=1e-6)
    world.reset()
    pos, _ = world.object_world_pose("red_block")
    assert pos[0] == pytest.approx(0.53727, abs=1e-3)
