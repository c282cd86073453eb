"""The recorder as a real process on real Zenoh: read back, validate, kill -9, recover."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import jsonschema
import msgspec
from mcap.reader import make_reader
from recorder_testkit import NS, Recorders, free_port, publish_events, recorder_toml, wait_until
from triplebus.runtime import BusConfig, Node, NodeConfig
from triplebus.schemas import Event, ModelConfig, RoleConfig, topics
from triplebus.services.recorder import (
    GAPS_METADATA,
    INFO_METADATA,
    LogReader,
    liveliness_topic,
    recover,
)


def _validate_all(path: Path) -> dict[str, int]:
    """Read with the stock mcap reader; validate every payload against its channel schema."""
    counts: dict[str, int] = {}
    validators: dict[int, jsonschema.protocols.Validator] = {}
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes, "finished file has an index"
        for schema, channel, message in reader.iter_messages():
            assert schema is not None and schema.encoding == "jsonschema"
            assert channel.message_encoding == "json"
            v = validators.get(schema.id)
            if v is None:
                s = json.loads(schema.data)
                cls = jsonschema.validators.validator_for(s)
                cls.check_schema(s)
                v = validators[schema.id] = cls(s)
            v.validate(json.loads(message.data))
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts


def test_records_bus_traffic_verbatim_and_validates(
    tmp_path: Path, hub: Node, recorders: Recorders
) -> None:
    out = tmp_path / "run.mcap"
    proc = recorders.start(out)
    sent = publish_events(hub, 50, skip={10, 11})
    ctl = topics.control(NS, "solver")
    swap = RoleConfig(header=hub.header(), role="solver", model=ModelConfig(model="m2"))
    hub.publish(ctl, swap)
    hub.publish_raw(f"triplebus/{NS}/nosuch/topic", b'{"odd": true}')
    # Readiness of the data, not a sleep: the recorder flushes at least every 0.5 s, so the
    # last payload appears in the (unfinished) file.
    wait_until(
        lambda: any(m.data == sent[-1] for m in LogReader(out).messages()), 20, "flushed data"
    )
    text = recorders.stop(proc)
    assert proc.returncode == 0, text

    counts = _validate_all(out)
    ev_key = topics.event(NS, "cli", "pub").key
    assert counts[ev_key] == 48
    assert counts[ctl.key] == 1
    assert counts[f"triplebus/{NS}/nosuch/topic"] == 1
    assert counts.get(liveliness_topic(NS), 0) >= 1  # at least the hub's own join

    with out.open("rb") as f:
        reader = make_reader(f)
        stored = [m.data for _, c, m in reader.iter_messages(topics=[ev_key])]
        assert stored == sent  # byte for byte, in order
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        names = [a.name for a in reader.iter_attachments()]
    assert meta[INFO_METADATA]["finished_cleanly"] == "true"
    assert meta[INFO_METADATA]["unknown_keys"] == "1"
    gaps = meta[GAPS_METADATA]
    assert gaps["complete"] == "false"
    assert "missing=2" in gaps["sender.hub"]
    assert "gaps.json" in names

    # publish_time is the sender's header time, sequence its header seq
    with out.open("rb") as f:
        for _, _, m in make_reader(f).iter_messages(topics=[ev_key]):
            h = msgspec.json.decode(m.data)["header"]
            assert (m.publish_time, m.sequence) == (h["sent_ns"], h["seq"])


def test_kill_9_then_recover(tmp_path: Path, hub: Node, recorders: Recorders) -> None:
    out = tmp_path / "crash.mcap"
    proc = recorders.start(out, flush_s=0.2)
    sent = publish_events(hub, 300)
    wait_until(
        lambda: any(m.data == sent[-1] for m in LogReader(out).messages()), 20, "flushed data"
    )
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    # unfinished: the stock seeking reader cannot use a summary
    broken = LogReader(out)
    got = [m.data for m in broken.messages() if m.topic.endswith("/event/cli/pub")]
    assert not broken.complete
    assert got == sent

    fixed = tmp_path / "fixed.mcap"
    report = recover(out, fixed)
    assert not report.was_complete and report.messages >= len(sent)
    counts = _validate_all(fixed)
    assert counts[topics.event(NS, "cli", "pub").key] == len(sent)
    with fixed.open("rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert meta[INFO_METADATA]["recovered"] == "true"
    assert meta[INFO_METADATA]["finished_cleanly"] == "false"
    assert meta[GAPS_METADATA]["complete"] == "true"


def test_recorder_stops_cleanly_even_when_publishing_continues(
    tmp_path: Path, hub: Node, recorders: Recorders
) -> None:
    out = tmp_path / "busy.mcap"
    proc = recorders.start(out)
    t_end = time.monotonic() + 0.5
    n = 0
    while time.monotonic() < t_end:
        publish_events(hub, 100)
        n += 100
    text = recorders.stop(proc, signal.SIGINT)
    assert proc.returncode == 0, text
    reader = LogReader(out)
    got = sum(1 for m in reader.messages([topics.event(NS, "cli", "pub").key]))
    assert reader.complete and 0 < got <= n


def test_recording_router_routes_between_clients_and_records_everything(
    tmp_path: Path,
) -> None:
    """The recorder as the router (deploy/configs/recording-router.toml's shape): two
    clients talk through it, and what they say is in its file."""
    port = free_port()
    out = tmp_path / "router.mcap"
    conf = recorder_toml(tmp_path / "rr.toml", port, out)
    conf.write_text(
        conf.read_text().replace(
            f'listen = []\nconnect = ["tcp/127.0.0.1:{port}"]',
            f'mode = "router"\nlisten = ["tcp/127.0.0.1:{port}"]\nconnect = []',
        )
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "triplebus.services.recorder", "--config", str(conf)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    client = BusConfig(mode="client", listen=[], connect=[f"tcp/127.0.0.1:{port}"])
    try:
        wait_until(lambda: _accepts(port) or proc.poll() is not None, 30, "the router's port")
        assert proc.poll() is None
        with (
            Node(NodeConfig(role="cli", ns=NS, instance="a", bus=client, heartbeat_s=0)) as a,
            Node(NodeConfig(role="cli", ns=NS, instance="b", bus=client, heartbeat_s=0)) as b,
        ):
            got: list[Event] = []
            b.subscribe(topics.event(NS, "cli", "a"), got.append)
            # Declared after the one above, on the same link: once a probe gets through,
            # the router has both subscriptions.
            probed = threading.Event()
            b.subscribe(topics.event(NS, "cli", "probe"), lambda _e: probed.set())
            b.announce()
            assert a.wait_for_peers("recorder", 1, 20) and a.wait_for_peers("cli", 1, 20)
            probe = a.publisher(topics.event(NS, "cli", "probe")).put
            deadline = time.monotonic() + 20
            while not probed.wait(0.1):
                assert time.monotonic() < deadline, "b's subscriptions never reached the router"
                probe(Event(header=a.header(), kind="probe", message=""))
            sent = publish_events(a, 40, instance="a")
            wait_until(lambda: len(got) == 40, 20, "b receiving a's events via the router")
            wait_until(
                lambda: any(m.data == sent[-1] for m in LogReader(out).messages()),
                20,
                "flushed data",
            )
        proc.send_signal(signal.SIGINT)
        text, _ = proc.communicate(timeout=30)
        assert proc.returncode == 0, text
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=10)
    with out.open("rb") as f:
        stored = [
            m.data for _, _, m in make_reader(f).iter_messages([topics.event(NS, "cli", "a").key])
        ]
    assert stored == sent


def _accepts(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), 0.2):
            return True
    except OSError:
        return False
