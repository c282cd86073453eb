from __future__ import annotations

import pytest
from triplebus.runtime import (
    FakeNetwork,
    NoPeer,
    PeerLost,
    RemoteError,
    RequestTimeout,
    key_matches,
)
from triplebus.schemas import (
    Event,
    ExecuteRequest,
    ExecuteResult,
    Message,
    RpcError,
    Status,
    topics,
)


@pytest.mark.parametrize(
    ("pattern", "key", "ok"),
    [
        ("a/b", "a/b", True),
        ("a/*", "a/b", True),
        ("a/*", "a/b/c", False),
        ("a/**", "a", True),
        ("a/**", "a/b/c", True),
        ("a/**/c", "a/c", True),
        ("a/**/c", "a/x/y/c", True),
        ("a/**/c", "a/x/y/d", False),
        ("triplebus/ns/rpc/sim/*/rep", "triplebus/ns/rpc/sim/w1/rep", True),
    ],
)
def test_key_matches_follows_zenoh_wildcards(pattern: str, key: str, ok: bool) -> None:
    assert key_matches(pattern, key) is ok


def _sim_handler(bus):  # type: ignore[no-untyped-def]
    def handle(req: Message) -> Message | None:
        assert isinstance(req, ExecuteRequest)
        if req.code == "raise":
            raise ValueError("broken code on line 1")
        if req.code == "silent":
            return None
        return ExecuteResult(header=bus.header(parent=req), ok=True, worker=bus.instance)

    return handle


def test_pubsub_roundtrips_through_json_and_filters_by_key() -> None:
    net = FakeNetwork()
    a, b = net.node("sim", "w1"), net.node("recorder", "r1")
    got: list[Status] = []
    b.subscribe(topics.status("default", "sim", "w1"), got.append)
    a.publish(
        topics.status("default", "sim", "w1"), Status(header=a.header(), role="sim", instance="w1")
    )
    a.publish(
        topics.status("default", "sim", "w2"), Status(header=a.header(), role="sim", instance="w2")
    )
    assert [s.instance for s in got] == ["w1"]
    assert got[0].header.sender == "w1" and got[0].header.seq == 1


def test_publish_refuses_wrong_type_for_topic() -> None:
    a = FakeNetwork().node("sim", "w1")
    with pytest.raises(TypeError, match="cannot be published"):
        a.publish(
            topics.status("default", "sim", "w1"), Event(header=a.header(), kind="x", message="")
        )


def test_request_reply_correlates_and_errors_are_typed() -> None:
    net = FakeNetwork()
    sim, cli = net.node("sim", "w1"), net.node("cli", "c1")
    sim.serve(_sim_handler(sim))
    req = ExecuteRequest(header=cli.header(episode_id="ep1"), code="pri.reset_robot()")
    rep = cli.request("sim", req, timeout=1)
    assert isinstance(rep, ExecuteResult)
    # the request went out under its id plus a random suffix (see `unguessable`)
    assert rep.header.parent_id.startswith(req.header.msg_id + ".")
    assert rep.header.episode_id == "ep1"
    with pytest.raises(RemoteError, match="ValueError: broken code") as err:
        cli.request("sim", ExecuteRequest(header=cli.header(), code="raise"), timeout=1)
    assert err.value.error_kind == "ValueError"
    with pytest.raises(RequestTimeout):
        cli.request("sim", ExecuteRequest(header=cli.header(), code="silent"), timeout=0.05)


def test_resent_request_is_answered_once_from_cache() -> None:
    net = FakeNetwork()
    sim, cli = net.node("sim", "w1"), net.node("cli", "c1")
    calls: list[str] = []
    inner = _sim_handler(sim)

    def counting(req: Message) -> Message | None:
        calls.append(req.header.msg_id)
        return inner(req)

    sim.serve(counting)
    req = ExecuteRequest(header=cli.header(), code="ok")
    first = cli.request("sim", req, timeout=1)
    second = cli.request("sim", req, timeout=1)
    # one execution, under the request's id plus its unguessable suffix (see `unguessable`)
    assert len(calls) == 1 and calls[0].startswith(req.header.msg_id + ".")
    assert first == second


def test_no_peer_and_peer_loss_with_failover() -> None:
    net = FakeNetwork()
    cli = net.node("cli", "c1")
    with pytest.raises(NoPeer):
        cli.request("sim", ExecuteRequest(header=cli.header(), code="x"), timeout=0.1)
    w1, w2 = net.node("sim", "w1"), net.node("sim", "w2")

    def dying(req: Message) -> Message | None:
        w1.close()  # dies mid-request, never replies
        return None

    w1.serve(dying)
    w2.serve(_sim_handler(w2))
    events: list[tuple[str, str, bool]] = []
    cli.on_peer(lambda r, i, a: events.append((r, i, a)))
    assert sorted(cli.peers("sim")) == ["w1", "w2"]
    rep = cli.request(
        "sim", ExecuteRequest(header=cli.header(), code="x"), timeout=1, instance=None, failover=1
    )
    # A fresh requester's round robin starts at the first instance to join, w1: it dies
    # mid-request and the request fails over to w2.
    assert isinstance(rep, ExecuteResult)
    assert ("sim", "w1", False) in events and rep.worker == "w2"
    w3 = net.node("sim", "w3")
    w3.serve(lambda req: w3.close())  # type: ignore[arg-type,func-returns-value]
    with pytest.raises(PeerLost):
        cli.request("sim", ExecuteRequest(header=cli.header(), code="x"), timeout=1, instance="w3")


def test_malformed_payload_is_counted_reported_and_dropped() -> None:
    net = FakeNetwork()
    sim, watcher = net.node("sim", "w1"), net.node("recorder", "r1")
    sim.serve(_sim_handler(sim))
    events: list[Event] = []
    watcher.subscribe(topics.event("default", "sim", "w1"), events.append)
    net.send(topics.rpc_request("default", "sim", "w1").key, b"\x00not json")
    net.send(topics.rpc_request("default", "sim", "w1").key, b'{"type":"Status","header":{}}')
    assert sim.dropped_malformed == 2
    assert [e.kind for e in events] == ["malformed_payload", "malformed_payload"]
    cli = net.node("cli", "c1")
    assert isinstance(
        cli.request("sim", ExecuteRequest(header=cli.header(), code="x"), timeout=1), ExecuteResult
    )


def test_draining_instance_refuses_new_requests_and_failover_moves_on() -> None:
    net = FakeNetwork()
    w1, w2, cli = net.node("sim", "w1"), net.node("sim", "w2"), net.node("cli", "c1")
    w1.serve(_sim_handler(w1))
    w2.serve(_sim_handler(w2))
    w1.drain()
    workers = {
        cli.request(
            "sim", ExecuteRequest(header=cli.header(), code="x"), timeout=1, failover=1
        ).worker  # type: ignore[attr-defined]
        for _ in range(4)
    }
    assert workers == {"w2"}
    # One refusal taught the requester: w1 was asked once, and is still alive (not dead).
    refusals = [m for m in net.messages(RpcError) if m.header.sender == "w1"]
    assert len(refusals) == 1 and refusals[0].error_kind == "Draining"  # type: ignore[attr-defined]
    assert sorted(cli.peers("sim")) == ["w1", "w2"]


def test_on_peer_reports_nodes_already_alive_then_changes() -> None:
    net = FakeNetwork()
    early = net.node("sim", "w1")
    early.announce()
    watcher = net.node("recorder", "r1")
    events: list[tuple[str, str, bool]] = []
    watcher.on_peer(lambda r, i, a: events.append((r, i, a)))
    assert events == [("sim", "w1", True)]
    early.close()
    assert events[-1] == ("sim", "w1", False)


def test_peer_table_counts_everyone_but_the_asker() -> None:
    from triplebus.runtime._bus import PeerTable

    t = PeerTable()
    for role, inst in (("solver", "s1"), ("solver", "s2"), ("recorder", "r1")):
        t.update(role, inst, True)
    assert t.count() == 3 and t.count(but=("recorder", "r1")) == 2
    assert t.count(but=("recorder", "elsewhere")) == 3
    t.update("solver", "s2", False)
    assert t.count(but=("recorder", "r1")) == 1
