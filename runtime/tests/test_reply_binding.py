"""A reply is accepted only from the instance the request went to (issue 16, deliverable 2):
on that instance's reply key, naming it as the sender, answering that request's id. Anything
else, even with the right id, is refused and the request waits for its own reply."""

from __future__ import annotations

import pytest
from triplebus.runtime import FakeNetwork
from triplebus.runtime._bus import Pending, header_factory
from triplebus.schemas import ExecuteRequest, ExecuteResult, Message, topics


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
