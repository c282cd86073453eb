"""The pure sim handler (no Zenoh) and the worker entry point's config."""

from __future__ import annotations

import itertools

import msgspec
import numpy as np
from triplebus.runtime import FakeBus, FakeNetwork, load_config
from triplebus.schemas import (
    CameraFrame,
    ExecuteRequest,
    ExecuteResult,
    Header,
    Message,
    ObserveRequest,
    RenderRequest,
    ResetRequest,
    RpcError,
    SceneObservation,
    SimplifyRequest,
)
from triplebus.services.sim import Sandbox, SimHandler
from triplebus.services.sim._handler import SimConfig

_seq = itertools.count()


def _hdr(parent: Message | None = None) -> Header:
    n = next(_seq)
    return Header(msg_id=f"test/{n}", parent_id=parent.header.msg_id if parent else "",
                  sender="test", sent_ns=0, seq=n)  # fmt: skip


def _handler(sandbox: Sandbox) -> SimHandler:
    return SimHandler(lambda req: _hdr(req), sandbox, instance="sim-a")


def test_execute_request_gets_a_typed_result(sandbox: Sandbox) -> None:
    h = _handler(sandbox)
    req = ExecuteRequest(header=_hdr(), code="pri.grab('red_block')")
    reply = h.handle(req)
    assert isinstance(reply, ExecuteResult) and reply.ok
    assert reply.header.parent_id == req.header.msg_id
    assert reply.worker == "sim-a" and reply.api_calls == ["grab('red_block')"]
    bad = h.handle(ExecuteRequest(header=_hdr(), code="pri.grab('x')"))
    assert isinstance(bad, ExecuteResult) and bad.error_kind == "unknown_object"


def _served(sandbox: Sandbox) -> tuple[SimHandler, FakeBus, FakeBus]:
    """The handler behind a node, as `triplebus-sim` serves it, and a client node."""
    net = FakeNetwork()
    sim, cli = net.node("sim", "sim-a"), net.node("cli", "c1")
    h = SimHandler(lambda req: sim.header(parent=req), sandbox, instance="sim-a")
    sim.serve(h)
    return h, sim, cli


def test_a_re_sent_request_is_executed_once_by_the_node(sandbox: Sandbox) -> None:
    """The handler keeps no cache: the node's reply cache answers the re-send."""
    h, _, cli = _served(sandbox)
    req = ExecuteRequest(header=cli.header(), code="pri.move_gripper_orientation('left', 0.05)")
    first = cli.request("sim", req, timeout=30)
    again = cli.request("sim", req, timeout=30)
    assert isinstance(first, ExecuteResult) and first.ok
    assert again == first and h.handled == 1


def test_a_guessed_request_id_does_not_get_another_requests_result(sandbox: Sandbox) -> None:
    """An attacker sends first under the id the victim will use; the victim's own code runs
    and its reply is computed from its own request."""
    h, _, victim = _served(sandbox)
    attacker = victim.network.node("cli", "evil")
    mine = ExecuteRequest(header=victim.header(), code="pri.grab('red_block')")
    forged = msgspec.structs.replace(
        mine, header=msgspec.structs.replace(mine.header, sender="evil"), code="x = 1"
    )
    assert forged.header.msg_id == mine.header.msg_id
    stolen = attacker.request("sim", forged, timeout=30)
    assert isinstance(stolen, ExecuteResult) and stolen.api_calls == []
    reply = victim.request("sim", mine, timeout=30)
    assert isinstance(reply, ExecuteResult) and reply.api_calls == ["grab('red_block')"]
    assert h.handled == 2


def test_reset_observe_render(sandbox: Sandbox) -> None:
    h = _handler(sandbox)
    obs = h.handle(ResetRequest(header=_hdr(), scene="partial"))
    assert isinstance(obs, SceneObservation) and obs.scene == "partial"
    block4 = next(o for o in obs.objects if o.name == "block4")
    assert block4.mass is None and block4.fixed is None  # not observable in this scene
    obs2 = h.handle(ObserveRequest(header=_hdr(), scene="observable"))
    assert isinstance(obs2, SceneObservation)
    red = next(o for o in obs2.objects if o.name == "red_block")
    assert red.shape == "square" and red.aliases == ["square_block"] and red.color == "red"
    frame = h.handle(RenderRequest(header=_hdr(), width=64, height=48))
    assert isinstance(frame, CameraFrame)
    rgb = np.frombuffer(frame.rgb, dtype=np.uint8)
    assert rgb.size == 64 * 48 * 3 and len(frame.depth) == 64 * 48 * 4
    too_big = h.handle(RenderRequest(header=_hdr(), width=100000, height=100000))
    assert isinstance(too_big, RpcError) and too_big.error_kind == "BadRequest"


def test_unsupported_request_is_an_rpc_error(sandbox: Sandbox) -> None:
    from triplebus.schemas import SceneObservation as Scene

    req = SimplifyRequest(header=_hdr(), instruction="x", scene=Scene(header=_hdr(), scene="o"))
    reply = _handler(sandbox).handle(req)
    assert isinstance(reply, RpcError) and reply.error_kind == "UnsupportedRequest"


def test_config_forbids_unknown_fields(tmp_path) -> None:  # type: ignore[no-untyped-def]
    good = tmp_path / "sim.toml"
    good.write_text('memory_mb = 1024\n[node]\nrole = "sim"\nns = "lab"\n')
    cfg = load_config(SimConfig, good)
    assert cfg.memory_mb == 1024 and cfg.node.ns == "lab"
    bad = tmp_path / "bad.toml"
    bad.write_text('memroy_mb = 1\n[node]\nrole = "sim"\n')
    import pytest
    from triplebus.runtime import ConfigError

    with pytest.raises(ConfigError, match="memroy_mb"):
        load_config(SimConfig, bad)


def test_render_of_a_named_scene_shows_its_initial_state(sandbox: Sandbox) -> None:
    h = _handler(sandbox)
    fresh = h.handle(RenderRequest(header=_hdr(), width=64, height=48, scene="observable"))
    moved = h.handle(ExecuteRequest(header=_hdr(), code="pri.grab('red_block')"))
    assert isinstance(moved, ExecuteResult) and moved.ok
    after = h.handle(RenderRequest(header=_hdr(), width=64, height=48))  # current: block lifted
    again = h.handle(RenderRequest(header=_hdr(), width=64, height=48, scene="observable"))
    assert isinstance(fresh, CameraFrame) and isinstance(after, CameraFrame)
    assert isinstance(again, CameraFrame)
    assert fresh.depth == again.depth  # a reset renders the same initial scene
    assert fresh.depth != after.depth
