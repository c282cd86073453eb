"""Real OpenCV on real pybullet frames from the sim's camera, against the sim's ground truth."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import cv2
import msgspec
import pytest
from triplebus.runtime import FakeNetwork
from triplebus.schemas import PerceiveRequest, SceneObservation
from triplebus.services.perception import (
    SYMMETRY,
    PerceptionHandler,
    annotate,
    camera_frame,
    perceive,
    wrap_angle,
)

SHAPES = {"red_block": "square", "green_block": "triangle", "blue_block": "circle",
          "yellow_block": "hexagon"}  # fmt: skip


def _check_against_truth(
    world: Any, objects: list[Any], pos_tol: float, yaw_tol_deg: float
) -> None:
    names = {o.name for o in objects}
    for spec in world.spec.objects:
        if spec.name not in names:
            continue
        o = next(x for x in objects if x.name == spec.name)
        pos, yaw = world.object_world_pose(spec.name)
        assert math.dist(o.position, pos) < pos_tol, spec.name
        period = SYMMETRY[o.shape]
        if period and o.confidence > 0.5:
            assert abs(wrap_angle(o.yaw - yaw, period)) < math.radians(yaw_tol_deg), spec.name


@pytest.mark.parametrize("size", [(320, 240), (640, 480)])
def test_observable_scene_as_published(observable_world: Any, size: tuple[int, int]) -> None:
    world = observable_world
    world.reset()
    rgb, depth, cam = world.render_rgbd(*size)
    result = perceive(rgb, depth, cam)
    by_name = {o.name: o for o in result.objects}
    assert set(by_name) == {*SHAPES, "white_mug", "black_mug"}
    for name, shape in SHAPES.items():
        assert by_name[name].shape == shape
        assert by_name[name].aliases == [f"{shape}_block"]
    assert by_name["white_mug"].kind == "mug" and by_name["white_mug"].color == "white"
    assert by_name["black_mug"].color == "black"
    _check_against_truth(world, result.objects, 0.005, 5.0)


def test_randomized_layouts_match_ground_truth(observable_world: Any) -> None:
    world = observable_world
    for seed in (1, 2, 3):
        world.reset(layout_seed=seed)
        rgb, depth, cam = world.render_rgbd(320, 240)
        result = perceive(rgb, depth, cam)
        clear = [o for o in result.objects if o.confidence > 0.5]
        blocks = [o for o in clear if o.kind == "block"]
        assert len(blocks) >= 1, (seed, [o.name for o in result.objects])  # the arm may hide some
        for o in blocks:
            assert o.name in SHAPES and o.shape == SHAPES[o.name], (seed, o)
        _check_against_truth(world, clear, 0.005, 6.0)
    world.reset()


def test_partial_scene_blocks_are_look_alikes(partial_world: Any) -> None:
    world = partial_world
    world.reset()
    rgb, depth, cam = world.render_rgbd(320, 240)
    result = perceive(rgb, depth, cam, scene="partial")
    blocks = [o for o in result.objects if o.kind == "block"]
    assert [o.name for o in blocks] == [f"block_{i}" for i in range(1, len(blocks) + 1)]
    assert len(blocks) == 4
    assert all(o.color == "gray" and o.shape == "square" and o.mass is None for o in blocks)
    assert {o.name for o in result.objects if o.kind == "mug"} == {"white_mug", "black_mug"}
    assert any("get_obj_mass" in n for n in result.notes)
    # With the scene's names as hints, the detections take them.
    hints = [msgspec.convert({"name": s.name, "kind": s.kind, "position": s.position},
                             type=__import__("triplebus.schemas", fromlist=["x"]).ObjectObservation)
             for s in world.spec.objects]  # fmt: skip
    named = perceive(rgb, depth, cam, scene="partial", hints=hints)
    assert {o.name for o in named.objects} == {s.name for s in world.spec.objects}
    _check_against_truth(world, named.objects, 0.005, 6.0)


def test_handler_over_the_fake_bus_and_foxglove_image(
    observable_world: Any, tmp_path: Path
) -> None:
    world = observable_world
    world.reset()
    rgb, depth, cam = world.render_rgbd(320, 240)
    net = FakeNetwork()
    server = net.node("perception", instance="p1")
    server.serve(PerceptionHandler(server))
    client = net.node("cli")
    frame = camera_frame(
        client.header(), rgb, depth, cam, frame_id="table_cam", stamp_ns=1_500_000_000
    )
    reply = client.request(
        "perception", PerceiveRequest(header=client.header(), frame=frame), timeout=10
    )
    assert isinstance(reply, SceneObservation) and reply.source == "perception"
    assert reply.frame_id == "table_cam" and len(reply.objects) == 6
    out = tmp_path / "annotated.png"
    assert cv2.imwrite(str(out), annotate(rgb, perceive(rgb, depth, cam), cam))
    assert cv2.imread(str(out)).shape == (240, 320, 3)
    server.close()
    client.close()
