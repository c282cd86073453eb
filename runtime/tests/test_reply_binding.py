"""A reply is accepted only from the instance the request went to (issue 16, deliverable 2):
on that instance's reply key, naming it as the sender, answering that request's id. Anything
else, even with the right id, is refused and the request waits for its own reply."""

from __future__ import annotations

import pytest
from triplebus.runtime import FakeNetwork
from triplebus.runtime._bus import Pending, header_factory
from triplebus.schemas import Event, ExecuteRequest, ExecuteResult, Message, topics


def _forged(req: Message, sender: str) -> ExecuteResult:
    return ExecuteResult(header=header_factory(sender)(parent=req), ok=True, worker=sender)


@pytest.mark.parametrize(
    ("key_instance", "sender"),
    [
        ("evil", "evil"),  # its own reply key, its own name
        ("w1", "evil"),  # the asked instance's key, another sender
        ("evil", "w1"),  # its own key, the asked instance's name
    ],
)
def test_a_reply_from_another_instance_is_refused(key_instance: str, sender: str) -> None:
    net = FakeNetwork()
    # The impostor hears the request first (FakeNetwork delivers in subscription order) and
    # answers at once; the asked instance answers after it.
    impostor = net.node("sim", "evil")

    def forge(req: Message) -> None:
        impostor.publish(topics.rpc_reply("default", "sim", key_instance), _forged(req, sender))

    impostor.subscribe(topics.Topic("triplebus/default/rpc/sim/*/req", ExecuteRequest), forge)
    sim, cli = net.node("sim", "w1"), net.node("cli", "c1")
    sim.serve(lambda req: ExecuteResult(header=sim.header(parent=req), ok=True, worker="w1"))
    rep = cli.request(
        "sim", ExecuteRequest(header=cli.header(), code="x = 1"), timeout=1, instance="w1"
    )
    assert isinstance(rep, ExecuteResult)
    assert rep.worker == "w1" and rep.header.sender == "w1"
    assert cli._pending.foreign == 1
    events = [e for e in net.messages(Event) if e.kind == "foreign_reply"]
    assert [e.detail["request"] for e in events] == [rep.header.parent_id]
    assert events[0].header.sender == "c1" and events[0].detail["sender"] == sender
    forged = [m for m in net.messages(ExecuteResult) if m.header.sender == sender != "w1"]
    assert forged or sender == "w1"  # the forgery was on the bus, and was not taken


def test_pending_binds_each_attempt_to_its_instance() -> None:
    pending = Pending()
    req = ExecuteRequest(header=header_factory("c1")(), code="x = 1")
    rid = req.header.msg_id
    fut = pending.add(rid, "sim", "w1")
    reply = ExecuteResult(header=header_factory("w2")(parent=req), ok=True)
    assert not pending.resolve(reply, "sim", "w2")  # went to w1, not w2
    assert not fut.done()
    # A failover re-binds the same id to the next instance: now w2's reply is the one.
    fut = pending.add(rid, "sim", "w2")
    assert pending.resolve(reply, "sim", "w2") and fut.result(0) is reply
    assert not pending.resolve(reply, "sim", "w2")  # answered once
    assert pending.foreign == 1


def test_only_the_first_foreign_reply_to_a_request_is_reported() -> None:
    seen: list[tuple[str, str, str]] = []
    pending = Pending(
        on_foreign=lambda r, role, inst, asked: seen.append((r.header.sender, inst, asked))
    )
    req = ExecuteRequest(header=header_factory("c1")(), code="x = 1")
    pending.add(req.header.msg_id, "sim", "w1")
    for sender in ("evil", "evil", "mallory"):
        forged = ExecuteResult(header=header_factory(sender)(parent=req), ok=True)
        assert not pending.resolve(forged, "sim", sender)
    assert pending.foreign == 3 and seen == [("evil", "evil", "w1")]
    # A request that ends (here: its timeout) forgets it was reported.
    pending.discard(req.header.msg_id)
    pending.add(req.header.msg_id, "sim", "w1")
    assert not pending.resolve(forged, "sim", "mallory")
    assert seen[-1] == ("mallory", "mallory", "w1")
