"""`triplebus bench bus`: raw zenoh-python against the typed runtime, across two processes.

Both sides receive the same way the runtime does (a Rust FIFO drained by one Python thread),
so the ratio isolates what the typed layer adds: header, encode, decode, dispatch. A raw run
with Zenoh's own callback delivery is reported too, for reference.

The parent process is the measurer; a child process (this module with `child` arguments)
echoes (latency) or counts (throughput).
"""

# zenoh-python's stubs leave undeclare() unannotated; everything else here is typed.
# mypy: disable-error-code="no-untyped-call"
from __future__ import annotations

import json
import os
import socket
import statistics
import subprocess
import sys
import threading
import time
from typing import Any

import msgspec
from triplebus.runtime import BusConfig, Node, NodeConfig
from triplebus.schemas import Event, topics

__all__ = ["run_bench"]

_SIZES = (256, 4096)
_NS = "bench"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _raw_conf(listen: list[str], connect: list[str]) -> Any:
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps(listen))
    c.insert_json5("connect/endpoints", json.dumps(connect))
    return c


def _event(node: Node, size: int) -> Event:
    """A typed message whose JSON encoding is `size` bytes (header included)."""
    probe = msgspec.json.encode(Event(header=node.header(), kind="bench", message=""))
    pad = max(0, size - len(probe))
    return Event(header=node.header(), kind="bench", message="x" * pad)


class _RawSub:
    """A raw zenoh-python subscription delivered either by Zenoh's callback or, like the
    runtime, through a FIFO drained by one Python thread."""

    def __init__(self, session: Any, key: str, fn: Any, delivery: str) -> None:
        import zenoh

        if delivery == "callback":
            self._sub = session.declare_subscriber(key, fn)
            return
        self._sub = session.declare_subscriber(key, zenoh.handlers.FifoChannel(65536))

        def pump(h: Any = self._sub.handler) -> None:
            while True:
                try:
                    fn(h.recv())
                except zenoh.ZError:
                    return

        threading.Thread(target=pump, daemon=True).start()

    def undeclare(self) -> None:
        self._sub.undeclare()


# --- child side --------------------------------------------------------------------------


def _child_raw(port: int, delivery: str) -> None:
    import zenoh

    with zenoh.open(_raw_conf([], [f"tcp/127.0.0.1:{port}"])) as s:
        pong = s.declare_publisher(
            "bench/raw/pong", congestion_control=zenoh.CongestionControl.BLOCK
        )
        done = s.declare_publisher(
            "bench/raw/done", congestion_control=zenoh.CongestionControl.BLOCK
        )
        count = 0
        first = last = 0

        def on_ping(sample: Any) -> None:
            pong.put(sample.payload)

        def on_data(sample: Any) -> None:
            nonlocal count, first, last
            last = time.perf_counter_ns()
            if count == 0:
                first = last
            count += 1

        def on_stop(_: Any) -> None:
            nonlocal count
            done.put(json.dumps({"count": count, "first": first, "last": last}).encode())
            count = 0

        subs = [
            _RawSub(s, f"bench/raw/{key}", fn, delivery)
            for key, fn in (("ping", on_ping), ("data", on_data), ("stop", on_stop))
        ]
        token = s.liveliness().declare_token("bench/raw/ready")
        sys.stdin.read()
        token.undeclare()
        for sub in subs:
            sub.undeclare()


def _child_typed(port: int) -> None:
    bus = BusConfig(listen=[], connect=[f"tcp/127.0.0.1:{port}"])
    with Node(
        NodeConfig(role="recorder", instance="bench-child", ns=_NS, bus=bus, heartbeat_s=0)
    ) as node:
        pong_t = topics.event(_NS, "cli", "pong")
        done_t = topics.event(_NS, "cli", "done")
        count = 0
        first = last = 0

        pong = node.publisher(pong_t).put

        def on_ping(msg: Event) -> None:
            pong(Event(header=node.header(parent=msg), kind="pong", message=msg.message))

        def on_data(msg: Event) -> None:
            nonlocal count, first, last
            last = time.perf_counter_ns()
            if count == 0:
                first = last
            count += 1

        def on_stop(msg: Event) -> None:
            nonlocal count
            node.publish(
                done_t,
                Event(
                    header=node.header(parent=msg),
                    kind="done",
                    message="",
                    detail={"count": count, "first": first, "last": last},
                ),
            )
            count = 0

        node.subscribe(topics.event(_NS, "cli", "ping"), on_ping)
        node.subscribe(topics.event(_NS, "cli", "data"), on_data)
        node.subscribe(topics.event(_NS, "cli", "stop"), on_stop)
        node.announce()
        sys.stdin.read()


# --- parent side -------------------------------------------------------------------------


def _spawn(args: list[str]) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "triplebus.cli._bench_bus", *args],
        stdin=subprocess.PIPE,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


def _stop_child(proc: subprocess.Popen[bytes]) -> None:
    try:
        assert proc.stdin is not None
        proc.stdin.close()
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _bench_raw(delivery: str, seconds: float, pings: int) -> dict[str, Any]:
    import zenoh

    port = _free_port()
    with zenoh.open(_raw_conf([f"tcp/127.0.0.1:{port}"], [])) as s:
        ready = threading.Event()
        live = s.liveliness().declare_subscriber(
            "bench/raw/ready", lambda smp: ready.set() if smp.kind == zenoh.SampleKind.PUT else None
        )
        child = _spawn(["child", "raw", delivery, str(port)])
        try:
            if not ready.wait(30):
                raise RuntimeError("bench child did not come up within 30 s")
            result: dict[str, Any] = {}
            for size in _SIZES:
                payload = b"x" * size
                ping = s.declare_publisher(
                    "bench/raw/ping", congestion_control=zenoh.CongestionControl.BLOCK
                )
                got = threading.Event()
                pong = _RawSub(s, "bench/raw/pong", lambda _, ev=got: ev.set(), delivery)
                time.sleep(0.2)  # let the subscription declarations settle before timing
                rtts: list[int] = []
                for i in range(pings + 100):
                    got.clear()
                    t0 = time.perf_counter_ns()
                    ping.put(payload)
                    if not got.wait(5):
                        raise RuntimeError("raw ping lost")
                    if i >= 100:  # warm-up
                        rtts.append(time.perf_counter_ns() - t0)
                pong.undeclare()
                result[f"rtt_{size}"] = _percentiles(rtts)
                result[f"tput_{size}"] = _raw_throughput(s, payload, seconds, delivery)
            return result
        finally:
            _stop_child(child)
            live.undeclare()


def _raw_throughput(s: Any, payload: bytes, seconds: float, delivery: str) -> float:
    import zenoh

    data = s.declare_publisher("bench/raw/data", congestion_control=zenoh.CongestionControl.BLOCK)
    stop = s.declare_publisher("bench/raw/stop", congestion_control=zenoh.CongestionControl.BLOCK)
    box: list[bytes] = []
    got = threading.Event()

    def on_done(sample: Any) -> None:
        box.append(sample.payload.to_bytes())
        got.set()

    done = _RawSub(s, "bench/raw/done", on_done, delivery)
    time.sleep(0.2)
    deadline = time.perf_counter() + seconds
    put = data.put
    while time.perf_counter() < deadline:
        for _ in range(1000):
            put(payload)
    stop.put(b"")
    if not got.wait(60):
        raise RuntimeError("raw throughput child did not report")
    done.undeclare()
    r = json.loads(box[0])
    return float(r["count"] / max(1e-9, (r["last"] - r["first"]) / 1e9))


def _bench_typed(seconds: float, pings: int) -> dict[str, Any]:
    port = _free_port()
    bus = BusConfig(listen=[f"tcp/127.0.0.1:{port}"], connect=[])
    with Node(
        NodeConfig(role="cli", instance="bench-parent", ns=_NS, bus=bus, heartbeat_s=0)
    ) as node:
        child = _spawn(["child", "typed", "fifo", str(port)])
        try:
            if not node.wait_for_peers("recorder", 1, 30):
                raise RuntimeError("bench child did not come up within 30 s")
            result: dict[str, Any] = {}
            ping_t = topics.event(_NS, "cli", "ping")
            data_t = topics.event(_NS, "cli", "data")
            stop_t = topics.event(_NS, "cli", "stop")
            got = threading.Event()
            done_box: list[Event] = []
            node.subscribe(topics.event(_NS, "cli", "pong"), lambda _, ev=got: ev.set())  # type: ignore[misc]

            def on_done(msg: Event) -> None:
                done_box.append(msg)
                got.set()

            node.subscribe(topics.event(_NS, "cli", "done"), on_done)
            time.sleep(0.2)
            for size in _SIZES:
                pad = _event(node, size).message
                rtts: list[int] = []
                ping = node.publisher(ping_t).put
                for i in range(pings + 100):
                    got.clear()
                    t0 = time.perf_counter_ns()
                    ping(Event(header=node.header(), kind="ping", message=pad))
                    if not got.wait(5):
                        raise RuntimeError("typed ping lost")
                    if i >= 100:
                        rtts.append(time.perf_counter_ns() - t0)
                result[f"rtt_{size}"] = _percentiles(rtts)
                # Throughput: every message gets a fresh header and is encoded, as in real use.
                got.clear()
                done_box.clear()
                deadline = time.perf_counter() + seconds
                put, header = node.publisher(data_t).put, node.header
                while time.perf_counter() < deadline:
                    for _ in range(1000):
                        put(Event(header=header(), kind="bench", message=pad))
                node.publish(stop_t, Event(header=node.header(), kind="stop", message=""))
                if not got.wait(60):
                    raise RuntimeError("typed throughput child did not report")
                d = done_box[0].detail
                result[f"tput_{size}"] = d["count"] / max(1e-9, (d["last"] - d["first"]) / 1e9)
            return result
        finally:
            _stop_child(child)


def _percentiles(ns: list[int]) -> dict[str, float]:
    q = statistics.quantiles(ns, n=100)
    return {"p50_us": q[49] / 1e3, "p99_us": q[98] / 1e3}


def _median_run(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Figure by figure, the median over rounds."""
    out: dict[str, Any] = {}
    for key, first in runs[0].items():
        if isinstance(first, dict):
            out[key] = {k: statistics.median(r[key][k] for r in runs) for k in first}
        else:
            out[key] = statistics.median(r[key] for r in runs)
    return out


def run_bench(seconds: float, pings: int, as_json: bool, rounds: int = 3) -> int:
    """Run all measurements and print them (table or one JSON object)."""
    from rich.console import Console
    from rich.table import Table

    console = Console(stderr=True)
    # Rounds interleave the three setups and the median of each figure is reported, so a
    # burst of load on this 2-core machine does not land on one setup only.
    runs: dict[str, list[dict[str, Any]]] = {"raw_fifo": [], "raw_callback": [], "typed": []}
    for r in range(rounds):
        with console.status(f"round {r + 1}/{rounds}: raw zenoh-python (FIFO delivery)…"):
            runs["raw_fifo"].append(_bench_raw("fifo", seconds, pings))
        with console.status(f"round {r + 1}/{rounds}: raw zenoh-python (callback delivery)…"):
            runs["raw_callback"].append(_bench_raw("callback", seconds, pings))
        with console.status(f"round {r + 1}/{rounds}: typed runtime…"):
            runs["typed"].append(_bench_typed(seconds, pings))
    raw, raw_cb, typed = (_median_run(runs[k]) for k in ("raw_fifo", "raw_callback", "typed"))
    figures: dict[str, Any] = {
        "raw_fifo": raw,
        "raw_callback": raw_cb,
        "typed": typed,
        "rounds": rounds,
        "ratios": {},
    }
    for size in _SIZES:
        figures["ratios"][f"rtt_p50_{size}_typed_over_raw"] = (
            typed[f"rtt_{size}"]["p50_us"] / raw[f"rtt_{size}"]["p50_us"]
        )
        figures["ratios"][f"tput_{size}_typed_over_raw"] = (
            typed[f"tput_{size}"] / raw[f"tput_{size}"]
        )
        figures["ratios"][f"tput_{size}_typed_over_raw_callback"] = (
            typed[f"tput_{size}"] / raw_cb[f"tput_{size}"]
        )
    if as_json:
        print(json.dumps(figures))
        return 0
    table = Table(title="triplebus bench bus (two processes, loopback)")
    for col in ("", "RTT p50 µs", "RTT p99 µs", "one-way msg/s"):
        table.add_column(col, justify="right")
    for size in _SIZES:
        for name, res in (("raw (fifo)", raw), ("raw (callback)", raw_cb), ("typed", typed)):
            table.add_row(
                f"{name} {size} B",
                f"{res[f'rtt_{size}']['p50_us']:.0f}",
                f"{res[f'rtt_{size}']['p99_us']:.0f}",
                f"{res[f'tput_{size}']:,.0f}",
            )
    Console().print(table)
    for k, v in figures["ratios"].items():
        print(f"{k}: {v:.2f}")
    return 0


if __name__ == "__main__":
    if len(sys.argv) >= 5 and sys.argv[1] == "child":
        kind, delivery, port = sys.argv[2], sys.argv[3], int(sys.argv[4])
        if kind == "raw":
            _child_raw(port, delivery)
        else:
            _child_typed(port)
