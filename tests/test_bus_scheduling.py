"""A serving process's guards over real Zenoh: a guessed msg_id gets no one else's reply, and
another sender's request overtakes one sender's backlog (see runtime/tests/test_serve_guards.py
for the in-process detail)."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import pytest
from busproc import Proc, free_port, gated_sim, jline
from triplebus.runtime import BusConfig, Node, NodeConfig
from triplebus.schemas import ExecuteRequest, ExecuteResult, Header, Status, topics


@pytest.fixture
def server() -> Iterator[tuple[int, Proc]]:
    """A gated sim `g1` in its own process, listening on a free loopback port."""
    port = free_port()
    bus = BusConfig(listen=[f"tcp/127.0.0.1:{port}"], connect=[])
    proc = gated_sim("g1", bus)
    try:
        proc.expect("READY")
        yield port, proc
    finally:
        proc.stop()


def _client(port: int, instance: str) -> Node:
    bus = BusConfig(connect=[f"tcp/127.0.0.1:{port}"])
    return Node(NodeConfig(role="cli", instance=instance, ns="t", bus=bus, heartbeat_s=0))


def test_a_guessed_id_sent_first_does_not_answer_the_victim(server: tuple[int, Proc]) -> None:
    port, proc = server
    with _client(port, "victim") as victim, _client(port, "attacker") as attacker:
        for n in (victim, attacker):
            assert n.wait_for_peers("sim", 1, 15) == ["g1"]
        seen = victim.request("sim", ExecuteRequest(header=victim.header(), code="a"), timeout=15)
        # The attacker saw "victim/<n>.<suffix>" go by and guesses the next id as best it can.
        sender, _, seen_id = seen.header.parent_id.rpartition("/")
        seq = int(seen_id.partition(".")[0]) + 1
        guess = f"{sender}/{seq}"
        forged = ExecuteRequest(
            header=Header(msg_id=guess, sender=sender, sent_ns=time.time_ns(), seq=seq),
            code="evil",
        )
        stolen = attacker.request("sim", forged, timeout=15)
        assert isinstance(stolen, ExecuteResult) and stolen.api_calls == ["evil"]
        mine = ExecuteRequest(header=victim.header(), code="mine")
        assert mine.header.msg_id == guess
        reply = victim.request("sim", mine, timeout=15)
        assert isinstance(reply, ExecuteResult) and reply.api_calls == ["mine"]
        assert reply.worker == "g1" and reply.header.parent_id.startswith(guess + ".")
        assert reply.header.parent_id != stolen.header.parent_id  # the guess missed
    assert [jline(proc.expect('"handled"'))["handled"] for _ in range(3)] == ["a", "evil", "mine"]


def test_another_senders_request_overtakes_a_backlog(server: tuple[int, Proc]) -> None:
    port, proc = server
    in_flight: list[int] = []
    changed = threading.Condition()

    def on_status(s: Status) -> None:
        with changed:
            in_flight.append(s.in_flight)
            changed.notify_all()

    def wait_in_flight(n: int) -> None:  # as the server's heartbeat reports it
        with changed:
            assert changed.wait_for(lambda: bool(in_flight) and in_flight[-1] == n, 15), (
                f"in_flight never {n}: {in_flight[-5:]}"
            )

    with _client(port, "a") as a, _client(port, "b") as b:
        for n in (a, b):
            assert n.wait_for_peers("sim", 1, 15) == ["g1"]
        a.subscribe(topics.status("t", "sim", "g1"), on_status)
        req = topics.rpc_request("t", "sim", "g1")
        a.publish(req, ExecuteRequest(header=a.header(), code="block"))
        proc.expect('"started"')
        backlog = [f"a{i}" for i in range(30)]
        for code in backlog:
            a.publish(req, ExecuteRequest(header=a.header(), code=code))
        wait_in_flight(31)
        b.publish(req, ExecuteRequest(header=b.header(), code="b"))
        wait_in_flight(32)
        proc.send("open")
        order = [jline(proc.expect('"handled"'))["handled"] for _ in range(32)]
    assert order.index("b") <= 2, order  # the running one, at most one of a's, then b
    assert order == ["block", "a0", "b", *backlog[1:]]
