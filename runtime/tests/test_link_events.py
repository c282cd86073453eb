"""A node cut off the bus says so: `disconnected` when it notices, `reconnected` with the
sequence numbers that may be lost when it is back. Real Zenoh on loopback: the hub the node
connects to goes away and comes back on the same port."""

from __future__ import annotations

import logging
import socket
import threading

from triplebus.runtime import BusConfig, Node, NodeConfig
from triplebus.schemas import Event, Status, topics

NS = "links"


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _hub(port: int) -> Node:
    bus = BusConfig(listen=[f"tcp/127.0.0.1:{port}"], connect=[])
    return Node(NodeConfig(role="cli", ns=NS, heartbeat_s=0, bus=bus))


def test_a_node_reports_its_reconnection_and_what_may_be_lost() -> None:
    port = _port()
    hub = _hub(port)
    node = Node(
        NodeConfig(
            role="sim",
            instance="w1",
            ns=NS,
            heartbeat_s=0.1,
            bus=BusConfig(
                mode="client", listen=[], connect=[f"tcp/127.0.0.1:{port}"], lease_ms=1000
            ),
        )
    )
    noticed = threading.Event()

    class Notice(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            if "no link to the bus any more" in record.getMessage():
                noticed.set()

    handler = Notice()
    logging.getLogger("triplebus.node").addHandler(handler)
    try:
        node.announce()
        seen: list[Status] = []
        got = threading.Event()
        hub.subscribe(topics.status_pattern(NS, "sim"), lambda m: (seen.append(m), got.set()))
        assert got.wait(15), "no heartbeat through the hub"
        hub.close()  # the node's only link goes; it keeps publishing heartbeats meanwhile
        assert noticed.wait(30), "the node never noticed it had lost its link"
        hub = _hub(port)
        events: list[Event] = []
        back = threading.Event()

        def on_event(ev: Event) -> None:
            events.append(ev)
            if ev.kind == "reconnected":
                back.set()

        hub.subscribe(topics.Topic(f"triplebus/{NS}/event/sim/w1", Event), on_event)
        assert back.wait(30), f"no reconnected event; saw {[e.kind for e in events]}"
        ev = next(e for e in events if e.kind == "reconnected")
        lo, hi = ev.detail["lost_seq_from"], ev.detail["lost_seq_to"]
        assert lo <= hi == ev.header.seq - 1
        assert ev.detail["down_s"] > 0
        # every heartbeat published before the cut was seen, and the range starts no later
        # than the first one published after it
        last_before = max(s.header.seq for s in seen)
        assert lo <= last_before + 1
    finally:
        logging.getLogger("triplebus.node").removeHandler(handler)
        node.close()
        hub.close()
