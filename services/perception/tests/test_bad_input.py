"""Broken, empty and odd frames give typed errors or low-confidence results, never a crash."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest
from triplebus.runtime import FakeNetwork, RemoteError, TriplebusError
from triplebus.schemas import CameraFrame, PerceiveRequest, RpcError, SceneObservation
from triplebus.services.perception import (
    FrameError,
    PerceptionHandler,
    SyntheticObject,
    camera_frame,
    frame_arrays,
    overhead_camera,
    perceive,
    render_synthetic,
)

CAM = overhead_camera(64, 48)


def _frame(**changes: object) -> CameraFrame:
    net = FakeNetwork()
    rgb, depth = render_synthetic([SyntheticObject("square", 0.56, 0.0)], CAM)
    frame = camera_frame(net.node("sim").header(), rgb, depth, CAM, frame_id="f")
    return msgspec.structs.replace(frame, **changes)


def test_frame_error_is_a_triplebus_error_saying_what_to_do() -> None:
    err = FrameError("rgb", "9216 bytes", "3 bytes")
    assert isinstance(err, TriplebusError)
    assert "rgb" in str(err) and "9216 bytes" in str(err) and "re-render" in str(err)


@pytest.mark.parametrize(
    "changes,field",
    [
        ({"rgb": b""}, "rgb"),
        ({"rgb": b"\x00" * 100}, "rgb"),
        ({"depth": b""}, "depth"),
        ({"depth": b"\x00" * 7}, "depth"),
        ({"camera": msgspec.structs.replace(CAM, width=0)}, "camera.width"),
        ({"camera": msgspec.structs.replace(CAM, fx=float("nan"))}, "camera.fx"),
        (
            {"camera": msgspec.structs.replace(CAM, world_from_camera=[1.0] * 16)},
            "camera.world_from_camera",
        ),
        (
            {"camera": msgspec.structs.replace(CAM, world_from_camera=[1.0] * 3)},
            "camera.world_from_camera",
        ),
        ({"camera": msgspec.structs.replace(CAM, width=100_000)}, "camera.width"),
    ],
)
def test_structurally_broken_frames_raise_frame_error(
    changes: dict[str, object], field: str
) -> None:
    with pytest.raises(FrameError) as info:
        frame_arrays(_frame(**changes))
    assert info.value.field == field


def test_arrays_of_the_wrong_shape_raise_frame_error() -> None:
    rgb, depth = render_synthetic([], CAM)
    with pytest.raises(FrameError):
        perceive(rgb[:10], depth, CAM)
    with pytest.raises(FrameError):
        perceive(rgb, depth[:, :10], CAM)
    with pytest.raises(FrameError):
        perceive(rgb.astype(np.float32), depth, CAM)  # type: ignore[arg-type]


@pytest.mark.parametrize("fill", [np.nan, np.inf, 0.0, -1.0, 1e9])
def test_depth_without_returns_gives_an_empty_low_confidence_result(fill: float) -> None:
    rgb = np.zeros((48, 64, 3), np.uint8)
    depth = np.full((48, 64), fill, np.float32)
    result = perceive(rgb, depth, CAM)
    assert result.objects == [] and result.confidence < 0.5 and result.notes


def test_random_garbage_never_crashes() -> None:
    rng = np.random.default_rng(0)
    for _ in range(10):
        rgb = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
        depth = rng.uniform(0.0, 2.0, (48, 64)).astype(np.float32)
        depth[rng.random((48, 64)) < 0.2] = np.nan
        result = perceive(rgb, depth, CAM)
        assert 0.0 <= result.confidence <= 1.0
        for o in result.objects:
            assert all(math.isfinite(v) for v in o.position)


def test_handler_answers_a_good_frame_with_a_perception_observation() -> None:
    net = FakeNetwork()
    node = net.node("perception", instance="p1")
    req = PerceiveRequest(header=net.node("cli").header(), frame=_frame())
    obs = PerceptionHandler(node).handle(req)
    assert isinstance(obs, SceneObservation) and obs.source == "perception"
    assert obs.header.parent_id == req.header.msg_id
    assert [o.color for o in obs.objects] == ["red"]


def test_a_corrupt_frame_over_the_fake_bus_is_a_typed_rpc_error() -> None:
    net = FakeNetwork()
    server = net.node("perception", instance="p1")
    server.serve(PerceptionHandler(server))
    client = net.node("cli")
    req = PerceiveRequest(header=client.header(), frame=_frame(rgb=b"\x01\x02"))
    with pytest.raises(RemoteError) as info:
        client.request("perception", req, timeout=5.0)
    assert info.value.error_kind == "FrameError" and not info.value.retryable
    good = PerceiveRequest(header=client.header(), frame=_frame())
    reply = client.request("perception", good, timeout=5.0)
    assert isinstance(reply, SceneObservation) and not isinstance(reply, RpcError)
    server.close()
    client.close()
