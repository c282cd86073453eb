"""perceive() on frames from the numpy ray caster: exact ground truth, no simulator."""

from __future__ import annotations

import math

import numpy as np
import pytest
from triplebus.services.perception import (
    SYMMETRY,
    SyntheticObject,
    overhead_camera,
    perceive,
    render_synthetic,
    wrap_angle,
)

RED, GREEN, BLUE, YELLOW = (217, 26, 26), (26, 178, 38), (26, 64, 230), (242, 217, 26)
WHITE, BLACK, GRAY, PURPLE = (242, 242, 242), (20, 20, 20), (153, 153, 153), (150, 40, 200)


def _yaw_error(shape: str, got: float, want: float) -> float:
    period = SYMMETRY[shape]
    return abs(wrap_angle(got - want, period)) if period else 0.0


def test_four_shapes_colours_positions_and_yaws() -> None:
    width = 320
    cam = overhead_camera(width, 240)
    truth = [
        SyntheticObject("square", 0.50, 0.15, 0.40, RED),
        SyntheticObject("triangle", 0.66, -0.15, -0.70, GREEN),
        SyntheticObject("circle", 0.40, -0.12, 0.0, BLUE),
        SyntheticObject("hexagon", 0.70, 0.12, 0.25, YELLOW),
    ]
    rgb, depth = render_synthetic(truth, cam)
    result = perceive(rgb, depth, cam)
    by_name = {o.name: o for o in result.objects}
    assert set(by_name) == {"red_block", "green_block", "blue_block", "yellow_block"}
    pos_tol = 0.003 if width >= 320 else 0.005
    for t in truth:
        colour = {RED: "red", GREEN: "green", BLUE: "blue", YELLOW: "yellow"}[t.rgb]
        o = by_name[f"{colour}_block"]
        assert o.shape == t.shape
        assert o.aliases == [f"{t.shape}_block"]
        assert math.dist(o.position, (t.x, t.y, 0.421 + 0.02)) < pos_tol
        assert _yaw_error(t.shape, o.yaw, t.yaw) < math.radians(6)
        assert o.size[2] == pytest.approx(0.04, abs=0.002)
        assert o.confidence > 0.6
    assert result.confidence > 0.7


def test_white_black_gray_and_unknown_colours() -> None:
    cam = overhead_camera(320, 240)
    objs = [
        SyntheticObject("square", 0.45, 0.1, 0.0, WHITE),
        SyntheticObject("square", 0.55, 0.1, 0.0, BLACK),
        SyntheticObject("square", 0.65, 0.1, 0.0, GRAY),
        SyntheticObject("square", 0.55, -0.1, 0.0, PURPLE),
    ]
    result = perceive(*render_synthetic(objs, cam), cam)
    colours = sorted(o.color for o in result.objects)
    assert colours == ["black", "gray", "unknown", "white"]
    unknown = next(o for o in result.objects if o.color == "unknown")
    assert unknown.name.startswith("block_")
    assert any("none of the known colours" in n for n in result.notes)


def test_yaw_is_reported_modulo_symmetry() -> None:
    cam = overhead_camera(320, 240)
    for shape, yaw in [("square", math.radians(80)), ("triangle", math.radians(100)),
                       ("hexagon", math.radians(-50))]:  # fmt: skip
        o = perceive(*render_synthetic([SyntheticObject(shape, 0.56, 0.0, yaw)], cam), cam).objects[
            0
        ]
        period = SYMMETRY[shape]
        assert -period / 2 <= o.yaw < period / 2
        assert _yaw_error(shape, o.yaw, yaw) < math.radians(6)


def test_stack_shows_the_top_block_and_its_support() -> None:
    cam = overhead_camera(320, 240)
    objs = [
        SyntheticObject("square", 0.56, 0.0, 0.0, GREEN),
        SyntheticObject("square", 0.565, 0.022, 0.0, RED, base=0.04),  # offset: lower face shows
    ]
    result = perceive(*render_synthetic(objs, cam), cam)
    by_name = {o.name: o for o in result.objects}
    assert by_name["red_block"].position[2] == pytest.approx(0.421 + 0.06, abs=0.003)
    assert by_name["red_block"].size[2] == pytest.approx(0.04, abs=0.003)
    assert "green_block" in by_name


def test_hidden_stack_is_noted() -> None:
    cam = overhead_camera(320, 240)
    objs = [SyntheticObject("square", 0.56, 0.0, 0.0, GRAY),
            SyntheticObject("square", 0.56, 0.0, 0.0, RED, base=0.04)]  # fmt: skip
    result = perceive(*render_synthetic(objs, cam), cam)
    assert [o.name for o in result.objects] == ["red_block"]
    assert any("stack" in n for n in result.notes)


def test_partial_scene_names_look_alike_blocks_by_position() -> None:
    cam = overhead_camera(320, 240)
    objs = [
        SyntheticObject("square", x, y, 0.1, GRAY)
        for x, y in [(0.7, 0.1), (0.4, 0.0), (0.55, -0.2)]
    ]
    result = perceive(*render_synthetic(objs, cam), cam, scene="partial")
    assert [o.name for o in result.objects] == ["block_1", "block_2", "block_3"]
    assert [round(o.position[0], 1) for o in result.objects] == [0.4, 0.6, 0.7]
    assert all(o.mass is None and o.fixed is None for o in result.objects)
    assert any("get_obj_mass" in n for n in result.notes)


def test_hints_name_detections_after_known_objects() -> None:
    from triplebus.schemas import ObjectObservation

    cam = overhead_camera(320, 240)
    objs = [
        SyntheticObject("square", 0.45, 0.1, 0.0, GRAY),
        SyntheticObject("square", 0.65, -0.1, 0.0, GRAY),
    ]
    hints = [ObjectObservation(name="block3", position=(0.452, 0.098, 0.44)),
             ObjectObservation(name="block1", position=(0.64, -0.1, 0.44))]  # fmt: skip
    result = perceive(*render_synthetic(objs, cam), cam, scene="partial", hints=hints)
    assert {o.name: round(o.position[0], 2) for o in result.objects} == {
        "block3": 0.45,
        "block1": 0.65,
    }


def test_empty_table_is_a_low_confidence_result() -> None:
    cam = overhead_camera(160, 120)
    result = perceive(*render_synthetic([], cam), cam)
    assert result.objects == []
    assert result.confidence < 0.5
    assert "no objects found above the table" in result.notes


def test_to_observation_is_a_perception_scene_observation() -> None:
    from triplebus.runtime import FakeNetwork

    cam = overhead_camera(160, 120)
    bus = FakeNetwork().node("perception", instance="p1")
    result = perceive(
        *render_synthetic([SyntheticObject("circle", 0.56, 0.0)], cam), cam, frame_id="f7"
    )
    obs = result.to_observation(bus.header())
    assert obs.source == "perception" and obs.frame_id == "f7"
    assert [o.name for o in obs.objects] == ["red_block"]
    assert np.isfinite(obs.confidence)


def test_tiny_frames_still_give_colours_and_positions() -> None:
    # 160x120: a block is ~7 px across, too coarse for shapes but not for colour and centre.
    cam = overhead_camera(160, 120)
    truth = {"red": (0.5, 0.15), "blue": (0.4, -0.12), "yellow": (0.7, 0.12)}
    rgbs = {"red": RED, "blue": BLUE, "yellow": YELLOW}
    objs = [SyntheticObject("square", x, y, 0.3, rgbs[c]) for c, (x, y) in truth.items()]
    result = perceive(*render_synthetic(objs, cam), cam)
    got = {o.color: o.position for o in result.objects}
    assert set(got) == set(truth)
    for c, (x, y) in truth.items():
        assert math.dist(got[c][:2], (x, y)) < 0.005
