"""`triplebus bench failover` and `triplebus bench bus --secure`: what faults and security cost.

failover: a request is held by the instance it went to, that instance's process is killed
(SIGKILL, a crash), and the requester detects the death from the liveliness token and sends
the request to the other instance, which answers. Timed from the kill: *detect* (the
requester's failover hook runs) and *reroute* (the other instance's reply is in).

secure: request/reply round trips between two processes through a router on loopback, the
plain router (TCP, no access control) against the secure one (TLS with client certificates,
user and password, the ACL generated from the access table), pings interleaved so that load
on the machine lands on both alike. The requester runs as the operator, the server as the
supervisor (the table lets an operator send it a `TaskSubmission`).
"""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from triplebus.runtime import BusConfig, Node, NodeConfig, load_config
from triplebus.schemas import (
    EpisodeResult,
    ExecuteRequest,
    ExecuteResult,
    Message,
    TaskSubmission,
)

__all__ = ["run_failover", "run_secure"]

_NS = "benchfault"


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _progress(line: str) -> None:
    print(line, file=sys.stderr, flush=True)  # stdout is for the figures (--json)


def _pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, round(q / 100 * (len(s) - 1)))]


# --- child processes ----------------------------------------------------------------------


def _serve_sim(port: int, instance: str, hold: bool) -> None:
    """A sim instance that answers at once, or (hold) never: it waits to be killed."""
    bus = BusConfig(connect=[f"tcp/127.0.0.1:{port}"])
    node = Node(NodeConfig(role="sim", instance=instance, ns=_NS, bus=bus, heartbeat_s=0))

    def handle(req: Message) -> Message:
        if hold:
            print("HELD", flush=True)
            threading.Event().wait()
        return ExecuteResult(header=node.header(parent=req), ok=True, worker=instance)

    node.serve(handle, concurrency=2)
    print("READY", flush=True)
    sys.stdin.read()  # until the parent closes stdin or kills this process


def _serve_supervisor(plain: int, secure_file: str) -> None:
    """An echo supervisor on both buses: answers every submission with a result at once."""
    nodes = [
        Node(
            NodeConfig(
                role="supervisor",
                instance="sup-plain",
                ns=_NS,
                heartbeat_s=0,
                bus=BusConfig(mode="client", listen=[], connect=[f"tcp/127.0.0.1:{plain}"]),
            )
        ),
        Node(
            load_config(
                NodeConfig,
                secure_file,
                [f"ns={_NS}", "instance=sup-secure", "heartbeat_s=0", "role=supervisor"],
            )
        ),
    ]
    for node in nodes:

        def handle(req: Message, node: Node = node) -> Message:
            assert isinstance(req, TaskSubmission)
            return EpisodeResult(header=node.header(parent=req), task_id=req.task_id,
                                 instruction=req.instruction, outcome="executed")  # fmt: skip

        node.serve(handle, concurrency=1)
    print("READY", flush=True)
    sys.stdin.read()


class _Child:
    def __init__(self, *args: str) -> None:
        self.p = subprocess.Popen(
            [sys.executable, "-m", "triplebus.cli._bench_faults", *args],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        )  # fmt: skip

    def expect(self, word: str, timeout: float = 60.0) -> None:
        assert self.p.stdout is not None
        done = threading.Event()
        seen: list[str] = []

        def read() -> None:
            assert self.p.stdout is not None
            for line in self.p.stdout:
                seen.append(line)
                if word in line:
                    done.set()
                    return

        threading.Thread(target=read, daemon=True).start()
        if not done.wait(timeout):
            self.stop()
            raise RuntimeError(f"the benchmark's child never said {word!r}: {seen[-5:]}")

    def kill(self) -> None:
        self.p.send_signal(signal.SIGKILL)
        self.p.wait(10)

    def stop(self) -> None:
        if self.p.poll() is None:
            assert self.p.stdin is not None
            self.p.stdin.close()
            try:
                self.p.wait(5)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(5)


# --- failover -----------------------------------------------------------------------------


class _FailoverSeen(logging.Handler):
    """When the node's failover (`Node.request(..., failover=1)`) moved the request on."""

    def __init__(self) -> None:
        super().__init__()
        self.at: list[float] = []

    def emit(self, record: logging.LogRecord) -> None:
        if "trying another instance" in record.getMessage():
            self.at.append(time.monotonic())


def _failover_round(node: Node, port: int, i: int, seen: _FailoverSeen) -> tuple[float, float]:
    # Only the holding instance is up when the request goes out, so it is the one asked;
    # the other joins before the kill, and the node's own failover must find it.
    held = _Child("sim", str(port), f"held-{i}", "hold")
    other: _Child | None = None
    try:
        held.expect("READY")
        _wait_peer(node, f"held-{i}")
        result: list[Any] = []
        req = ExecuteRequest(header=node.header(), code="x")
        t = threading.Thread(
            target=lambda: result.append(node.request("sim", req, timeout=60, failover=1))
        )
        t.start()
        held.expect("HELD")
        other = _Child("sim", str(port), f"other-{i}", "answer")
        other.expect("READY")
        _wait_peer(node, f"other-{i}")
        seen.at.clear()
        t0 = time.monotonic()
        held.kill()
        t.join(60)
        t2 = time.monotonic()
        assert seen.at and result and isinstance(result[0], ExecuteResult), result
        assert result[0].worker == f"other-{i}"
        return seen.at[0] - t0, t2 - t0
    finally:
        held.stop()
        if other is not None:
            other.stop()


def _wait_peer(node: Node, instance: str) -> None:
    deadline = time.monotonic() + 30
    while instance not in node.peers("sim"):
        if time.monotonic() > deadline:
            raise RuntimeError(f"sim/{instance} never appeared")
        time.sleep(0.01)


def run_failover(rounds: int, as_json: bool, progress: Callable[[str], None] = _progress) -> int:
    """Kill the instance holding a request, `rounds` times; print detect / reroute times."""
    port = _port()
    bus = BusConfig(listen=[f"tcp/127.0.0.1:{port}"], connect=[])
    detect: list[float] = []
    reroute: list[float] = []
    seen = _FailoverSeen()
    node_log = logging.getLogger("triplebus.node")
    node_log.addHandler(seen)
    node_log.propagate = False  # its warnings are what is measured, not output
    with Node(NodeConfig(role="cli", ns=_NS, bus=bus, heartbeat_s=0)) as node:
        for i in range(rounds):
            d, r = _failover_round(node, port, i, seen)
            detect.append(d)
            reroute.append(r)
            if not as_json:
                progress(f"round {i + 1}/{rounds}: detected {d * 1e3:.0f} ms, answered "
                         f"{r * 1e3:.0f} ms after the kill")  # fmt: skip
    figures: dict[str, Any] = {
        "rounds": rounds,
        "detect_ms": {"p50": statistics.median(detect) * 1e3, "max": max(detect) * 1e3},
        "reroute_ms": {"p50": statistics.median(reroute) * 1e3, "max": max(reroute) * 1e3},
    }
    if as_json:
        print(json.dumps(figures))
    else:
        print(f"dead instance detected: p50 {figures['detect_ms']['p50']:.0f} ms, max "
              f"{figures['detect_ms']['max']:.0f} ms; rerouted and answered: p50 "
              f"{figures['reroute_ms']['p50']:.0f} ms, max {figures['reroute_ms']['max']:.0f} ms "
              f"({rounds} kills)")  # fmt: skip
    return 0


# --- secure -------------------------------------------------------------------------------


def run_secure(pings: int, as_json: bool, progress: Callable[[str], None] = _progress) -> int:
    """Round trips through the plain router against the secure one."""
    from triplebus.runtime.access import default_identities
    from triplebus.runtime.pki import make_pki

    with tempfile.TemporaryDirectory(prefix="triplebus-bench-") as tmp:
        sp, pp = _port(), _port()
        ep = f"tls/127.0.0.1:{sp}"
        progress("making certificates…")
        pki = make_pki(Path(tmp), default_identities(), listen=[ep], connect=[ep])
        routers = [
            subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "triplebus.cli",
                    "router",
                    "--config",
                    str(pki.directory / "router.json5"),
                ],
                stdout=subprocess.PIPE,
                text=True,
            ),
            subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "triplebus.cli",
                    "router",
                    "--listen",
                    f"tcp/127.0.0.1:{pp}",
                ],
                stdout=subprocess.PIPE,
                text=True,
            ),
        ]
        server: _Child | None = None
        try:
            for r in routers:
                assert r.stdout is not None and "listening" in r.stdout.readline()
            server = _Child("supervisor", str(pp), str(pki.node_file("supervisor")))
            server.expect("READY")
            plain_bus = BusConfig(mode="client", listen=[], connect=[f"tcp/127.0.0.1:{pp}"])
            plain = Node(NodeConfig(role="cli", ns=_NS, heartbeat_s=0, bus=plain_bus))
            secure = Node(
                load_config(NodeConfig, pki.node_file("operator"), [f"ns={_NS}", "heartbeat_s=0"])
            )
            with plain, secure:
                rtt: dict[str, list[float]] = {"plain": [], "secure": []}
                targets = {"plain": (plain, "sup-plain"), "secure": (secure, "sup-secure")}
                for node, inst in targets.values():
                    deadline = time.monotonic() + 30
                    while inst not in node.peers("supervisor") and time.monotonic() < deadline:
                        time.sleep(0.01)
                for i in range(pings + 50):  # the first 50 of each warm up
                    if i % 500 == 0:
                        progress(f"round trips {i}/{pings + 50}…")
                    for name, (node, inst) in targets.items():
                        sub = TaskSubmission(header=node.header(), task_id=f"t{i}",
                                             instruction="ping")  # fmt: skip
                        t0 = time.perf_counter()
                        rep = node.request("supervisor", sub, timeout=30, instance=inst)
                        dt = time.perf_counter() - t0
                        assert isinstance(rep, EpisodeResult)
                        if i >= 50:
                            rtt[name].append(dt * 1e6)
        finally:
            if server is not None:
                server.stop()
            for r in routers:
                r.send_signal(signal.SIGTERM)
                r.wait(10)
    figures: dict[str, Any] = {
        k: {"p50_us": _pct(v, 50), "p99_us": _pct(v, 99)} for k, v in rtt.items()
    }
    figures["pings"] = pings
    figures["secure_over_plain_p50"] = figures["secure"]["p50_us"] / figures["plain"]["p50_us"]
    if as_json:
        print(json.dumps(figures))
    else:
        for k in ("plain", "secure"):
            print(f"{k:6s} router: round trip p50 {figures[k]['p50_us']:.0f} µs, "
                  f"p99 {figures[k]['p99_us']:.0f} µs")  # fmt: skip
        print(f"TLS + ACL cost: x{figures['secure_over_plain_p50']:.2f} at p50 "
              f"({pings} round trips each, interleaved)")  # fmt: skip
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    match sys.argv[1:]:
        case ["sim", port, instance, mode]:
            _serve_sim(int(port), instance, mode == "hold")
        case ["supervisor", plain, secure_file]:
            _serve_supervisor(int(plain), secure_file)
        case _:
            sys.exit(f"usage: {sys.argv[0]} sim PORT INSTANCE hold|answer | supervisor PORT FILE")
