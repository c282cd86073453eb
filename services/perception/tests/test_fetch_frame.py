"""Perception fetches its own frame: a `PerceiveRequest` without one has a sim worker render
the scene, so the frame crosses the bus once (sim to perception); one with a frame (the older
shape) is perceived as it is."""

from __future__ import annotations

import msgspec
import pytest
from triplebus.runtime import FakeBus, FakeNetwork, RemoteError
from triplebus.schemas import (
    CameraFrame,
    Message,
    PerceiveRequest,
    RenderRequest,
    ResetRequest,
    SceneObservation,
    topics,
)
from triplebus.services.perception import (
    PerceptionHandler,
    SyntheticObject,
    camera_frame,
    overhead_camera,
    render_synthetic,
)

CAM = overhead_camera(160, 120)
SCENE = [SyntheticObject("square", 0.5, 0.15, 0.3, (217, 26, 26))]  # one red block


class Sim:
    """A sim worker stand-in: renders the synthetic scene; `answer` replaces its reply."""

    def __init__(self, net: FakeNetwork, answer: str = "frame") -> None:
        self.bus = net.node("sim", "sim-1")
        self.asked: list[RenderRequest] = []
        self.answer = answer
        self.bus.serve(self.handle)

    def handle(self, req: Message) -> Message | None:
        assert isinstance(req, RenderRequest)
        self.asked.append(req)
        if self.answer == "silence":
            return None
        if self.answer == "refuse":
            raise ValueError("no such scene 'moon'")
        if self.answer == "other":
            return SceneObservation(header=self.bus.header(parent=req), scene=req.scene)
        return camera_frame(
            self.bus.header(parent=req), *render_synthetic(SCENE, CAM), CAM, frame_id="sim-1/9"
        )


def _perception(net: FakeNetwork) -> FakeBus:
    node = net.node("perception", "p1")
    node.serve(PerceptionHandler(node))
    return node


def test_a_request_without_a_frame_is_rendered_by_a_sim_worker() -> None:
    net = FakeNetwork()
    sim = Sim(net)
    _perception(net)
    cli = net.node("supervisor", "sup-1")
    req = PerceiveRequest(
        header=cli.header(episode_id="ep-7"), scene="partial", layout_seed=4, render_timeout_s=5
    )
    obs = cli.request("perception", req, timeout=10)
    assert isinstance(obs, SceneObservation) and obs.source == "perception"
    assert [o.color for o in obs.objects] == ["red"] and obs.frame_id == "sim-1/9"
    (sent,) = net.messages(PerceiveRequest)  # as sent: its id has an unguessable suffix
    assert obs.header.parent_id == sent.header.msg_id and obs.header.episode_id == "ep-7"
    (render,) = sim.asked
    assert (render.scene, render.layout_seed) == ("partial", 4)  # reset to that scene
    assert render.header.parent_id == sent.header.msg_id and render.header.episode_id == "ep-7"
    # One frame on the bus: the sim's reply, to perception.
    frames = [(key, m) for key, m in _decoded(net) if isinstance(m, CameraFrame)]
    assert [key for key, _ in frames] == [topics.rpc_reply("default", "sim", "sim-1").key]
    assert net.messages(ResetRequest) == []


def test_a_request_with_a_frame_is_perceived_as_it_is() -> None:
    net = FakeNetwork()
    sim = Sim(net)
    _perception(net)
    cli = net.node("cli")
    frame = camera_frame(cli.header(), *render_synthetic(SCENE, CAM), CAM, frame_id="mine")
    obs = cli.request("perception", PerceiveRequest(header=cli.header(), frame=frame), timeout=10)
    assert isinstance(obs, SceneObservation) and obs.frame_id == "mine"
    assert sim.asked == []


def test_the_older_request_shape_still_decodes() -> None:
    # A PerceiveRequest as an earlier supervisor sent it (and logs hold it): frame and scene.
    cli = FakeBus("supervisor")
    frame = camera_frame(cli.header(), *render_synthetic(SCENE, CAM), CAM, frame_id="old")
    old = msgspec.json.encode(
        {
            "type": "PerceiveRequest",
            "header": msgspec.to_builtins(cli.header()),
            "frame": msgspec.to_builtins(frame),
            "scene": "observable",
        }
    )
    req = msgspec.json.decode(old, type=topics.RPC["perception"][0])
    assert isinstance(req, PerceiveRequest) and req.frame == frame
    assert (req.layout_seed, req.render_timeout_s) == (None, 30.0)
    obs = PerceptionHandler(FakeBus("perception")).handle(req)
    assert [o.name for o in obs.objects] == ["red_block"]


@pytest.mark.parametrize(
    ("answer", "kind", "text"),
    [
        ("refuse", "RemoteError", "sim/sim-1 answered ValueError: no such scene 'moon'"),
        ("other", "RenderError", "answered a RenderRequest with SceneObservation"),
        ("silence", "RequestTimeout", "no reply from sim/sim-1 to RenderRequest"),
    ],
)
def test_a_render_that_fails_is_a_typed_error_reply(answer: str, kind: str, text: str) -> None:
    net = FakeNetwork()
    Sim(net, answer)
    _perception(net)
    cli = net.node("supervisor")
    req = PerceiveRequest(header=cli.header(), render_timeout_s=0.2)
    with pytest.raises(RemoteError) as info:
        cli.request("perception", req, timeout=10)
    assert info.value.error_kind == kind and text in info.value.remote_message


def test_no_sim_worker_is_a_typed_error_reply() -> None:
    net = FakeNetwork()
    _perception(net)
    cli = net.node("supervisor")
    with pytest.raises(RemoteError) as info:
        cli.request("perception", PerceiveRequest(header=cli.header()), timeout=10)
    assert info.value.error_kind == "NoPeer" and "role 'sim'" in info.value.remote_message


def _decoded(net: FakeNetwork) -> list[tuple[str, Message]]:
    out = []
    for key, payload in net.log:
        try:
            out.append((key, msgspec.json.decode(payload, type=topics.type_for_key(key))))
        except (ValueError, msgspec.DecodeError):
            continue
    return out
