"""Real Zenoh between real processes: peer-to-peer, through a router, timeouts, death, garbage."""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from busproc import Proc, free_port, gated_sim, jline, peer
from triplebus.runtime import BusConfig, Node, NodeConfig, PeerLost, RequestTimeout
from triplebus.schemas import Event, ExecuteRequest, ExecuteResult, topics


@pytest.fixture
def procs() -> Iterator[list[Proc]]:
    started: list[Proc] = []
    yield started
    for p in started:
        p.stop()


def hub(port: int) -> BusConfig:
    return BusConfig(listen=[f"tcp/127.0.0.1:{port}"], connect=[])


def spoke(port: int) -> BusConfig:
    return BusConfig(connect=[f"tcp/127.0.0.1:{port}"])


def test_peers_exchange_typed_messages_and_requests(procs: list[Proc]) -> None:
    port = free_port()
    with Node(NodeConfig(role="cli", ns="t", bus=hub(port), heartbeat_s=0)) as me:
        procs.append(peer("serve", "sim", "w1", spoke(port)))
        procs.append(peer("listen", "recorder", "r1", spoke(port)))
        for p in procs:
            p.expect("READY")
        assert me.wait_for_peers("sim", 1, 15) == ["w1"]
        assert me.wait_for_peers("recorder", 1, 15) == ["r1"]
        # The listener (a third process) sees the sim's heartbeats: peers meshed by gossip.
        line = procs[1].expect('"status": "w1"')
        assert jline(line)["seq"] >= 1
        req = ExecuteRequest(header=me.header(episode_id="ep-7"), code="pri.reset_robot()")
        rep = me.request("sim", req, timeout=10)
        assert isinstance(rep, ExecuteResult) and rep.worker == "w1"
        assert rep.header.parent_id.startswith(req.header.msg_id + ".")
        assert rep.header.episode_id == "ep-7"
        procs[0].expect(req.header.msg_id)


def test_clients_through_a_router_process(procs: list[Proc]) -> None:
    port = free_port()
    router = Proc(
        [sys.executable, "-m", "triplebus.cli", "router", "--listen", f"tcp/127.0.0.1:{port}"]
    )
    procs.append(router)
    router.expect("listening on")
    client = BusConfig(mode="client", listen=[], connect=[f"tcp/127.0.0.1:{port}"])
    procs.append(peer("serve", "sim", "w1", client))
    procs[-1].expect("READY")
    with Node(NodeConfig(role="cli", ns="t", bus=client, heartbeat_s=0)) as me:
        assert me.wait_for_peers("sim", 1, 15) == ["w1"]
        rep = me.request("sim", ExecuteRequest(header=me.header(), code="x = 1"), timeout=10)
        assert isinstance(rep, ExecuteResult) and rep.ok


def test_request_timeout_fires_and_late_reply_is_ignored(procs: list[Proc]) -> None:
    port = free_port()
    with Node(NodeConfig(role="cli", ns="t", bus=hub(port), heartbeat_s=0)) as me:
        sim = gated_sim("w1", spoke(port))
        procs.append(sim)
        sim.expect("READY")
        me.wait_for_peers("sim", 1, 15)
        with pytest.raises(RequestTimeout, match="no reply from sim/w1"):
            me.request("sim", ExecuteRequest(header=me.header(), code="block"), timeout=0.3)
        sim.expect('"started"')  # it timed out while its handler was held
        sim.send("open")
        sim.expect('"handled": "block"')  # the late reply is sent now
        # The node still works after the timeout, and the late reply answers nothing.
        rep = me.request("sim", ExecuteRequest(header=me.header(), code="ok"), timeout=10)
        assert isinstance(rep, ExecuteResult) and rep.api_calls == ["ok"]


def test_killed_process_is_detected_through_liveliness_and_fails_pending(procs: list[Proc]) -> None:
    port = free_port()
    with Node(NodeConfig(role="cli", ns="t", bus=hub(port), heartbeat_s=0)) as me:
        victim = gated_sim("w1", spoke(port))
        procs.append(victim)
        victim.expect("READY")
        me.wait_for_peers("sim", 1, 15)
        left = threading.Event()
        me.on_peer(
            lambda role, inst, alive: (
                left.set() if (role, inst, alive) == ("sim", "w1", False) else None
            )
        )
        errors: list[BaseException] = []

        def ask() -> None:
            try:
                me.request("sim", ExecuteRequest(header=me.header(), code="block"), timeout=60)
            except BaseException as exc:  # collected for the assertion below
                errors.append(exc)

        t = threading.Thread(target=ask)
        t.start()
        victim.expect("started")  # the request is held mid-handler
        victim.kill9()
        # How fast is a benchmark's business; here only that it is detected, and fails `ask`.
        assert left.wait(30), "kill -9 not detected through liveliness"
        t.join(30)
        assert errors and isinstance(errors[0], PeerLost)
        assert me.peers("sim") == []


def test_malformed_payload_does_not_kill_the_receiver(procs: list[Proc]) -> None:
    port = free_port()
    with Node(NodeConfig(role="cli", ns="t", bus=hub(port), heartbeat_s=0)) as me:
        procs.append(peer("serve", "sim", "w1", spoke(port)))
        procs[0].expect("READY")
        me.wait_for_peers("sim", 1, 15)
        events: list[Event] = []
        got = threading.Event()
        me.subscribe(topics.event("t", "sim", "w1"), lambda e: (events.append(e), got.set()))
        key = topics.rpc_request("t", "sim", "w1").key
        # Probe until the sim's first error event arrives: then our event subscription has
        # reached the sim, and every later event will be seen.
        deadline = time.monotonic() + 15
        while not got.wait(0.2):
            assert time.monotonic() < deadline, "no event from the sim for a malformed probe"
            me.publish_raw(key, b"probe")
        garbage = (b"\xff\xfe", b"{}", b'{"type":"ExecuteRequest"}', b"[1,2,3]")
        for payload in garbage:
            me.publish_raw(key, payload)

        def reports() -> list[Event]:  # events about the garbage (a late probe's is 5 bytes)
            return [e for e in events if e.detail.get("size") != len(b"probe")]

        deadline = time.monotonic() + 10
        while len(reports()) < 4 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert {e.kind for e in reports()} == {"malformed_payload"}
        assert sorted(e.detail["size"] for e in reports()) == sorted(len(g) for g in garbage)
        rep = me.request("sim", ExecuteRequest(header=me.header(), code="still alive"), timeout=10)
        assert isinstance(rep, ExecuteResult)


def test_peers_command_lists_live_nodes(procs: list[Proc]) -> None:
    import json
    import subprocess

    port = free_port()
    with Node(NodeConfig(role="cli", ns="t", bus=hub(port), heartbeat_s=0)):
        procs.append(peer("serve", "sim", "w1", spoke(port)))
        procs.append(peer("listen", "recorder", "r1", spoke(port)))
        for p in procs:
            p.expect("READY")
        out = subprocess.run(
            [sys.executable, "-m", "triplebus.cli", "peers", "--json", "--ns", "t",
             "--connect", f"tcp/127.0.0.1:{port}"],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert out.returncode == 0, out.stderr
        assert json.loads(out.stdout) == {"recorder": ["r1"], "sim": ["w1"]}
        # --links: each node's heartbeat says how many others it sees; here all are meshed.
        out = subprocess.run(
            [sys.executable, "-m", "triplebus.cli", "peers", "--json", "--links", "--ns", "t",
             "--connect", f"tcp/127.0.0.1:{port}"],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert out.returncode == 0, out.stderr
        links = json.loads(out.stdout)
        assert links["nodes"] == {"recorder": ["r1"], "sim": ["w1"]}
        assert links["sees"] == {"r1": links["others"], "w1": links["others"]}, links

        def health(*expect: str) -> subprocess.CompletedProcess[str]:
            return subprocess.run(
                [sys.executable, "-m", "triplebus.cli", "peers", "--ns", "t",
                 "--connect", f"tcp/127.0.0.1:{port}", *expect],
                capture_output=True, text=True, timeout=60,
            )  # fmt: skip

        assert health("--expect", "sim", "--expect", "recorder=1").returncode == 0
        short = health("--expect", "sim=2", "--expect", "solver")
        assert short.returncode == 3
        assert "expected 1 more live sim" in short.stderr
        assert "expected 1 more live solver" in short.stderr
    # Nobody in this namespace: exit 1, and a bus config that cannot be read: exit 2.
    nobody = subprocess.run(
        [sys.executable, "-m", "triplebus.cli", "peers", "--ns", "empty", "--wait", "0.5",
         "--connect", f"tcp/127.0.0.1:{free_port()}"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert nobody.returncode == 1 and "no triplebus nodes seen" in nobody.stderr
    bad = subprocess.run(
        [sys.executable, "-m", "triplebus.cli", "peers", "--bus-config", "/nonexistent.toml"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert bad.returncode == 2 and "ConfigError" in bad.stderr


def test_a_request_nobody_could_take_is_reported_as_unsent() -> None:
    """Its header's seq was used but nothing was published: the node says so, so that a
    recorder does not count the number as a lost message."""
    from triplebus.runtime import NoPeer

    port = free_port()
    with Node(NodeConfig(role="cli", instance="c", ns="t", bus=hub(port), heartbeat_s=0)) as me:
        got: list[Event] = []
        seen = threading.Event()
        me.subscribe(topics.event("t", "cli", "c"), lambda e: (got.append(e), seen.set()))
        req = ExecuteRequest(header=me.header(), code="x = 1")
        with pytest.raises(NoPeer):
            me.request("sim", req, timeout=1, peer_wait=0.2)
        assert seen.wait(10)
        (ev,) = got
        assert ev.kind == "unsent" and ev.header.seq > req.header.seq
        assert ev.detail["seq"] == req.header.seq and ev.detail["role"] == "sim"
        assert ev.detail["msg_id"].startswith(req.header.msg_id + ".")  # its unguessable id


def test_a_typed_publisher_checks_the_type_of_every_message() -> None:
    """The fast path (a message of exactly the topic's type) and the union path deliver;
    a message of another type is refused every time, not only the first."""
    port = free_port()
    with Node(NodeConfig(role="cli", instance="c", ns="t", bus=hub(port), heartbeat_s=0)) as me:
        events: list[Event] = []
        requests: list[ExecuteRequest] = []
        arrived = threading.Condition()

        def keep(box: list[Any]) -> Callable[[Any], None]:
            def add(msg: Any) -> None:
                with arrived:
                    box.append(msg)
                    arrived.notify_all()

            return add

        me.subscribe(topics.event("t", "cli", "c"), keep(events))
        req_topic = topics.rpc_request("t", "sim", "w1")
        me.subscribe(req_topic, keep(requests))
        put_event = me.publisher(topics.event("t", "cli", "c")).put
        put_request = me.publisher(req_topic).put
        # Probe until each subscription has delivered a probe: then both reach these publishers.
        deadline = time.monotonic() + 15
        while True:
            if not events:
                put_event(Event(header=me.header(), kind="k", message="probe"))
            if not requests:
                put_request(ExecuteRequest(header=me.header(), code="probe"))
            with arrived:
                if arrived.wait_for(lambda: bool(events and requests), 0.2):
                    break
            assert time.monotonic() < deadline, "a subscription never received its probe"
        published = me.stats.published
        for _ in range(2):
            with pytest.raises(TypeError, match="cannot be published"):
                put_event(ExecuteRequest(header=me.header(), code="x = 1"))
            with pytest.raises(TypeError, match="cannot be published"):
                put_request(Event(header=me.header(), kind="k", message=""))
        put_event(Event(header=me.header(), kind="k", message="hello"))
        put_request(ExecuteRequest(header=me.header(), code="x = 1"))

        def real() -> tuple[list[str], list[str]]:  # a late probe may still arrive
            return (
                [e.message for e in events if e.message != "probe"],
                [r.code for r in requests if r.code != "probe"],
            )

        with arrived:
            assert arrived.wait_for(lambda: all(real()), 10), "the good messages never arrived"
        assert real() == (["hello"], ["x = 1"])
        assert me.stats.published - published == 2
