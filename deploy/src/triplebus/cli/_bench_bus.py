"""`triplebus bench bus`: raw zenoh-python against the typed runtime, across two processes.

Raw and typed traffic run over the *same* pair of Zenoh sessions (the two nodes' own), so
they share the Zenoh configuration, the links and the processes; the only difference is the
typed layer: header, encode, decode, dispatch. A raw receiver takes each sample's payload
bytes out of Zenoh, as any consumer of a message must; the typed one also decodes them.

Raw delivery is measured two ways: through a Rust FIFO drained by one Python thread (how
the runtime receives) and through Zenoh's own callback.

A fourth kind, `json_only`, is the bound on any typed runtime with a msgspec JSON wire: the
same message shape encoded and decoded over a raw FIFO, its header built inline and
constant, and no runtime code at all (no counter, no id, no type check, no dispatch). What
separates it from raw is the codec; what separates typed from it is the runtime.

Measurements interleave: pings alternate kind by kind, and throughput runs in short bursts
that cycle through the kinds, so load bursts on this 2-core machine land on all kinds alike.
Every burst must arrive complete (congestion control BLOCK); a lost message fails the
benchmark.

The parent process is the measurer; a child process (this module with `child PORT`) echoes
pings and counts bursts.
"""

# zenoh-python's stubs leave undeclare() unannotated; everything else here is typed.
# mypy: disable-error-code="no-untyped-call"
from __future__ import annotations

import contextlib
import json
import socket
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import msgspec
from triplebus.runtime import BusConfig, Node, NodeConfig, each_sample
from triplebus.schemas import Event, Header, topics

__all__ = ["run_bench"]

_SIZES = (256, 4096)
_NS = "bench"
_KINDS = ("raw_fifo", "raw_callback", "typed", "json_only")
_CHILD_ROLE = "bench-echo"
_WARMUP_PINGS = 100
_REPORT_TIMEOUT_S = 30.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _node(role: str, bus: BusConfig) -> Node:
    return Node(NodeConfig(role=role, instance=role, ns=_NS, bus=bus, heartbeat_s=0))


def _raw_key(kind: str, what: str) -> str:
    return f"triplebus/{_NS}/raw/{kind}/{what}"


def _typed_topic(what: str) -> topics.Topic:
    return topics.event(_NS, "bench", what)


def _event(node: Node, size: int) -> Event:
    """A typed message whose JSON encoding is `size` bytes (header included)."""
    probe = msgspec.json.encode(Event(header=node.header(), kind="bench", message=""))
    pad = max(0, size - len(probe))
    return Event(header=node.header(), kind="bench", message="x" * pad)


class _RawSub:
    """A raw subscription on the node's own session, FIFO-drained by a thread or callback.

    `close()` undeclares it and joins the thread: a daemon thread still inside Zenoh while
    the interpreter shuts down is unwound through Rust frames, and the process aborts
    ("FATAL: exception not rethrown") after the benchmark has printed its figures.
    """

    def __init__(self, node: Node, key: str, fn: Callable[[Any], None], kind: str) -> None:
        import zenoh

        session = node.session
        self._thread: threading.Thread | None = None
        if kind == "raw_callback":
            self._sub = session.declare_subscriber(key, fn)
            return
        self._sub = session.declare_subscriber(key, zenoh.handlers.FifoChannel(65536))

        # The runtime's own drain loop, so raw and typed receive the same way.
        chan = self._sub.handler
        self._thread = threading.Thread(
            target=each_sample(fn), args=(chan.recv, chan.try_recv), name=f"raw:{key}", daemon=True
        )
        self._thread.start()

    def close(self) -> None:
        import zenoh

        with contextlib.suppress(zenoh.ZError):
            self._sub.undeclare()
        if self._thread is not None:
            self._thread.join(5)


def _raw_publisher(node: Node, key: str) -> Any:
    import zenoh

    return node.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)


_encode = msgspec.json.encode
_decode = msgspec.json.Decoder(Event).decode


def _json_only(sender: str, kind: str, text: str, parent_id: str = "") -> bytes:
    """A `json_only` message: an Event with a constant header, encoded; nothing else."""
    header = Header(
        msg_id=sender + "/1", parent_id=parent_id, sender=sender, sent_ns=time.time_ns(), seq=1
    )
    return _encode(Event(header=header, kind=kind, message=text))


# --- child side --------------------------------------------------------------------------


class _Counter:
    """Messages of one kind received in the current burst, with first/last receive times."""

    def __init__(self) -> None:
        self.count = 0
        self.first = 0
        self.last = 0

    def hit(self) -> None:
        self.last = time.perf_counter_ns()
        if self.count == 0:
            self.first = self.last
        self.count += 1


def _child(port: int) -> None:
    bus = BusConfig(listen=[], connect=[f"tcp/127.0.0.1:{port}"])
    with _node(_CHILD_ROLE, bus) as node:
        counters = {k: _Counter() for k in _KINDS}
        keep: list[_RawSub] = []
        for kind in ("raw_fifo", "raw_callback"):
            pong = _raw_publisher(node, _raw_key(kind, "pong")).put
            c = counters[kind]

            def on_data(sample: Any, c: _Counter = c) -> None:
                sample.payload.to_bytes()  # a consumer needs the bytes of every message
                c.hit()

            def raw_echo(sample: Any, pong: Any = pong) -> None:
                pong(sample.payload.to_bytes())  # a responder reads the request, as typed does

            keep.append(_RawSub(node, _raw_key(kind, "ping"), raw_echo, kind))
            keep.append(_RawSub(node, _raw_key(kind, "data"), on_data, kind))
        json_pong = _raw_publisher(node, _raw_key("json_only", "pong")).put
        json_count = counters["json_only"]

        def json_echo(sample: Any) -> None:
            ping = _decode(sample.payload.to_bytes())
            json_pong(_json_only(_CHILD_ROLE, "pong", ping.message, ping.header.msg_id))

        def json_data(sample: Any) -> None:
            _decode(sample.payload.to_bytes())
            json_count.hit()

        keep.append(_RawSub(node, _raw_key("json_only", "ping"), json_echo, "raw_fifo"))
        keep.append(_RawSub(node, _raw_key("json_only", "data"), json_data, "raw_fifo"))
        typed_pong = node.publisher(_typed_topic("pong")).put
        done = node.publisher(_typed_topic("done")).put
        typed = counters["typed"]

        def on_ping(msg: Event) -> None:
            typed_pong(Event(header=node.header(parent=msg), kind="pong", message=msg.message))

        def on_stop(msg: Event) -> None:
            # Data and stop arrive on different subscription threads: wait (bounded) until the
            # whole burst is counted before reporting.
            c, sent = counters[msg.detail["kind"]], int(msg.detail["sent"])
            deadline = time.monotonic() + _REPORT_TIMEOUT_S / 2
            while c.count < sent and time.monotonic() < deadline:
                time.sleep(0.001)
            report = {"count": c.count, "first": c.first, "last": c.last}
            c.count = c.first = c.last = 0  # in place: the data callbacks hold this counter
            done(Event(header=node.header(parent=msg), kind="done", message="", detail=report))

        node.subscribe(_typed_topic("ping"), on_ping)
        node.subscribe(_typed_topic("data"), lambda _msg: typed.hit())
        node.subscribe(_typed_topic("stop"), on_stop)
        node.announce()
        sys.stdin.read()
        for sub in keep:
            sub.close()


# --- parent side -------------------------------------------------------------------------


class _Parent:
    """The measuring side: one pong/done receiver per kind, senders bound per payload size.

    Declared Zenoh subscribers are kept in `keep`: one that is garbage-collected is undeclared.
    """

    def __init__(self, node: Node) -> None:
        self.node = node
        self.got = threading.Event()
        self.reports: list[Event] = []
        self.keep: list[_RawSub] = []
        self.ping: dict[str, Callable[[], None]] = {}
        self.burst: dict[str, Callable[[float], int]] = {}

        def on_done(msg: Event) -> None:
            self.reports.append(msg)
            self.got.set()

        # Declared before the pongs: once `handshake` has a pong back, the child knows this.
        node.subscribe(_typed_topic("done"), on_done)

        def raw_pong(sample: Any) -> None:
            sample.payload.to_bytes()  # a raw receiver takes the bytes, as the child's do
            self.got.set()

        def json_pong(sample: Any) -> None:
            _decode(sample.payload.to_bytes())
            self.got.set()

        for kind in ("raw_fifo", "raw_callback"):
            self.keep.append(_RawSub(node, _raw_key(kind, "pong"), raw_pong, kind))
        self.keep.append(_RawSub(node, _raw_key("json_only", "pong"), json_pong, "raw_fifo"))
        node.subscribe(_typed_topic("pong"), lambda _m: self.got.set())
        self._stop = node.publisher(_typed_topic("stop")).put

    def prepare(self, size: int) -> None:
        """Bind the per-kind ping and burst senders for one payload size."""
        node = self.node
        payload = b"x" * size
        for kind in ("raw_fifo", "raw_callback"):
            ping_put = _raw_publisher(node, _raw_key(kind, "ping")).put
            data_put = _raw_publisher(node, _raw_key(kind, "data")).put

            def raw_ping(put: Any = ping_put) -> None:
                put(payload)

            self.ping[kind] = raw_ping

            def raw_burst(seconds: float, put: Any = data_put) -> int:
                sent = 0
                deadline = time.perf_counter() + seconds
                while time.perf_counter() < deadline:
                    for _ in range(1000):
                        put(payload)
                    sent += 1000
                return sent

            self.burst[kind] = raw_burst
        pad = _event(node, size).message
        typed_ping = node.publisher(_typed_topic("ping")).put
        typed_data = node.publisher(_typed_topic("data")).put
        header = node.header
        self.ping["typed"] = lambda: typed_ping(Event(header=header(), kind="ping", message=pad))

        def typed_burst(seconds: float) -> int:
            # Every message gets a fresh header and is encoded, as in real use.
            sent = 0
            deadline = time.perf_counter() + seconds
            while time.perf_counter() < deadline:
                for _ in range(1000):
                    typed_data(Event(header=header(), kind="bench", message=pad))
                sent += 1000
            return sent

        self.burst["typed"] = typed_burst
        json_ping = _raw_publisher(node, _raw_key("json_only", "ping")).put
        json_data = _raw_publisher(node, _raw_key("json_only", "data")).put
        me = node.instance
        self.ping["json_only"] = lambda: json_ping(_json_only(me, "ping", pad))

        def json_burst(seconds: float) -> int:
            # `_json_only` inlined: this is the bound, so not even a helper call is paid.
            encode, now, msg_id = _encode, time.time_ns, me + "/1"
            sent = 0
            deadline = time.perf_counter() + seconds
            while time.perf_counter() < deadline:
                for _ in range(1000):
                    header = Header(msg_id=msg_id, sender=me, sent_ns=now(), seq=1)
                    json_data(encode(Event(header=header, kind="bench", message=pad)))
                sent += 1000
            return sent

        self.burst["json_only"] = json_burst

    def handshake(self, timeout: float = 30.0) -> None:
        """Ping each kind until it answers: subscription declarations take a moment to
        reach the other session (longer on a loaded host), and a sleep is only a guess."""
        deadline = time.monotonic() + timeout
        for kind in _KINDS:
            while True:
                self.got.clear()
                self.ping[kind]()
                if self.got.wait(0.2):
                    break
                if time.monotonic() > deadline:
                    raise RuntimeError(f"{kind}: no pong within {timeout} s")
        time.sleep(0.05)  # let a late duplicate answer of the handshake land before timing

    def rtts(self, pings: int) -> dict[str, list[int]]:
        out: dict[str, list[int]] = {k: [] for k in _KINDS}
        for i in range(pings + _WARMUP_PINGS):
            for kind in _KINDS:
                self.got.clear()
                t0 = time.perf_counter_ns()
                self.ping[kind]()
                if not self.got.wait(5):
                    raise RuntimeError(f"{kind} ping lost")
                if i >= _WARMUP_PINGS:
                    out[kind].append(time.perf_counter_ns() - t0)
        return out

    def throughput(self, kind: str, seconds: float) -> float:
        """One burst of `kind`; messages per second as received by the child."""
        self.got.clear()
        self.reports.clear()
        sent = self.burst[kind](seconds)
        self._stop(
            Event(
                header=self.node.header(),
                kind="stop",
                message="",
                detail={"kind": kind, "sent": sent},
            )
        )
        if not self.got.wait(_REPORT_TIMEOUT_S) or not self.reports:
            raise RuntimeError(f"the bench child did not report a {kind} burst")
        r = self.reports[0].detail
        if r["count"] != sent:
            raise RuntimeError(f"{kind}: {sent} sent, {r['count']} received")
        return float(r["count"] / max(1e-9, (r["last"] - r["first"]) / 1e9))


def _percentiles(ns: list[int]) -> dict[str, float]:
    q = statistics.quantiles(ns, n=100)
    return {"p50_us": q[49] / 1e3, "p99_us": q[98] / 1e3}


def _measure(seconds: float, pings: int, rounds: int, progress: Callable[[str], None]) -> Any:
    port = _free_port()
    with _node("bench-parent", BusConfig(listen=[f"tcp/127.0.0.1:{port}"], connect=[])) as node:
        child = subprocess.Popen(
            [sys.executable, "-m", "triplebus.cli._bench_bus", "child", str(port)],
            stdin=subprocess.PIPE,
        )
        parent: _Parent | None = None
        try:
            if not node.wait_for_peers(_CHILD_ROLE, 1, 30):
                raise RuntimeError("bench child did not come up within 30 s")
            parent = _Parent(node)
            figures: dict[str, dict[str, Any]] = {k: {} for k in _KINDS}
            for size in _SIZES:
                parent.prepare(size)
                parent.handshake()
                progress(f"{size} B: {pings} interleaved round trips per kind")
                for kind, ns in parent.rtts(pings).items():
                    figures[kind][f"rtt_{size}"] = _percentiles(ns)
                rates: dict[str, list[float]] = {k: [] for k in _KINDS}
                for r in range(rounds):
                    for kind in _KINDS:
                        progress(f"{size} B: throughput round {r + 1}/{rounds}, {kind}")
                        rates[kind].append(parent.throughput(kind, seconds))
                for kind in _KINDS:
                    figures[kind][f"tput_{size}"] = statistics.median(rates[kind])
                    figures[kind][f"tput_{size}_bursts"] = rates[kind]
            return figures
        finally:
            if parent is not None:
                for sub in parent.keep:
                    sub.close()
            assert child.stdin is not None
            child.stdin.close()
            try:
                child.wait(10)
            except subprocess.TimeoutExpired:
                child.kill()
                child.wait()


def run_bench(seconds: float, pings: int, as_json: bool, rounds: int = 5) -> int:
    """Run all measurements and print them (table or one JSON object)."""
    from rich.console import Console
    from rich.table import Table

    console = Console(stderr=True)
    with console.status("starting…") as status:
        figures = _measure(seconds, pings, rounds, lambda s: status.update(s))
    raw, raw_cb = figures["raw_fifo"], figures["raw_callback"]
    ratios: dict[str, float] = {}
    for size in _SIZES:
        for name in ("typed", "json_only"):
            res = figures[name]
            ratios[f"rtt_p50_{size}_{name}_over_raw"] = (
                res[f"rtt_{size}"]["p50_us"] / raw[f"rtt_{size}"]["p50_us"]
            )
            ratios[f"tput_{size}_{name}_over_raw"] = res[f"tput_{size}"] / raw[f"tput_{size}"]
            ratios[f"tput_{size}_{name}_over_raw_callback"] = (
                res[f"tput_{size}"] / raw_cb[f"tput_{size}"]
            )
    out = {**figures, "rounds": rounds, "burst_s": seconds, "ratios": ratios}
    if as_json:
        print(json.dumps(out))
        return 0
    table = Table(title="triplebus bench bus (two processes, loopback, one session each)")
    for col in ("", "RTT p50 µs", "RTT p99 µs", "one-way msg/s (median burst)"):
        table.add_column(col, justify="right")
    for size in _SIZES:
        for name, kind in (
            ("raw (fifo)", "raw_fifo"),
            ("raw (callback)", "raw_callback"),
            ("typed", "typed"),
            ("JSON only (bound)", "json_only"),
        ):
            res = figures[kind]
            table.add_row(
                f"{name} {size} B",
                f"{res[f'rtt_{size}']['p50_us']:.0f}",
                f"{res[f'rtt_{size}']['p99_us']:.0f}",
                f"{res[f'tput_{size}']:,.0f}",
            )
    Console().print(table)
    for k, v in ratios.items():
        print(f"{k}: {v:.2f}")
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "child":
        _child(int(sys.argv[2]))
