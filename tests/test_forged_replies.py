"""Replies bound to the instance asked, across processes (issue 16, deliverable 2).

On the plain bus anyone may publish on any reply key. An impostor process answers every sim
request at once, three ways: on its own reply key, on the asked instance's key under its own
name, and on its own key under the asked instance's name; the genuine instance answers only
once it has seen those go by. The requester takes none of the three (they arrived while it
waited) and gets the genuine reply."""

from __future__ import annotations

import queue
import sys
from pathlib import Path

import msgspec
import pytest
from busproc import Proc, free_port, jline
from triplebus.runtime import BusConfig, Node, NodeConfig
from triplebus.schemas import Event, ExecuteRequest, ExecuteResult, topics

pytestmark = pytest.mark.slow

ACL_PROC = Path(__file__).with_name("acl_proc.py")


def _proc(mode: str, instance: str, bus: BusConfig) -> Proc:
    cfg = NodeConfig(role="sim", ns="t", instance=instance, bus=bus, heartbeat_s=0)
    return Proc([sys.executable, str(ACL_PROC), mode, msgspec.json.encode(cfg).decode()])


def test_a_reply_from_any_other_instance_is_not_taken() -> None:
    port = free_port()
    bus = BusConfig(mode="client", listen=[], connect=[f"tcp/127.0.0.1:{port}"])
    procs = [Proc([sys.executable, "-m", "triplebus.cli", "router",
                   "--listen", f"tcp/127.0.0.1:{port}"])]  # fmt: skip
    try:
        procs[0].expect("listening on", 30)
        procs += [_proc("patient", "w1", bus), _proc("impostor", "evil", bus)]
        sim, impostor = procs[1:]
        for p in procs[1:]:
            p.expect("ready", 30)
        with Node(NodeConfig(role="cli", ns="t", instance="c1", bus=bus, heartbeat_s=0)) as cli:
            events: queue.Queue[Event] = queue.Queue()
            cli.subscribe(topics.event("t", "cli", "c1"), events.put)
            # Both tokens: each is declared after its node's subscriptions.
            assert sorted(cli.wait_for_peers("sim", 2, 20)) == ["evil", "w1"]
            # The genuine instance answers once the forgeries have gone by.
            req = ExecuteRequest(header=cli.header(), code="x = 1")
            rep = cli.request("sim", req, timeout=20, instance="w1")
            forged = jline(impostor.expect("forged", 10))
            assert jline(sim.expect("answering", 10))["forged_seen"] == 3
            assert isinstance(rep, ExecuteResult)
            assert (rep.worker, rep.header.sender) == ("w1", "w1")
            assert forged["forged"] == rep.header.parent_id
            # All three arrived while the request waited, and were refused; the first is
            # reported as an event on the requester's event topic.
            assert cli._pending.foreign == 3, "".join(impostor.stderr)
            ev = events.get(timeout=10)
            assert ev.kind == "foreign_reply" and ev.detail["request"] == rep.header.parent_id
            assert events.empty()
    finally:
        for p in procs:
            p.stop()
