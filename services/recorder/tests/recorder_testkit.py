"""Helpers shared by the recorder tests (imported by name; see conftest.py)."""

from __future__ import annotations

import contextlib
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import msgspec
from triplebus.runtime import BusConfig, Node
from triplebus.schemas import Event, topics

NS = "rectest"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_until(cond: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.02)


def client_bus(port: int) -> BusConfig:
    return BusConfig(listen=[], connect=[f"tcp/127.0.0.1:{port}"])


def recorder_toml(path: Path, port: int, out: Path, **extra: object) -> Path:
    lines = [f"path = {str(out)!r}"]
    lines += [f"{k} = {msgspec.json.encode(v).decode()}" for k, v in extra.items()]
    lines += [
        "[node]",
        'role = "recorder"',
        f"ns = {NS!r}",
        "heartbeat_s = 0",
        "[node.bus]",
        "listen = []",
        f'connect = ["tcp/127.0.0.1:{port}"]',
    ]
    path.write_text("\n".join(lines) + "\n")
    return path


class Recorders:
    """Starts recorder subprocesses and always kills them at teardown."""

    def __init__(self, tmp: Path, port: int, hub: Node) -> None:
        self.tmp, self.port, self.hub = tmp, port, hub
        self.procs: list[subprocess.Popen[bytes]] = []

    def start(self, out: Path, **extra: object) -> subprocess.Popen[bytes]:
        n = len(self.procs)
        conf = recorder_toml(self.tmp / f"rec{n}.toml", self.port, out, **extra)
        before = set(self.hub.peers("recorder"))
        proc = subprocess.Popen(
            [sys.executable, "-m", "triplebus.services.recorder", "--config", str(conf)],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
        )
        self.procs.append(proc)
        wait_until(
            lambda: bool(set(self.hub.peers("recorder")) - before) or proc.poll() is not None,
            20,
            "the recorder's liveliness token",
        )
        assert proc.poll() is None, proc.stdout.read().decode() if proc.stdout else ""
        return proc

    def stop(self, proc: subprocess.Popen[bytes], sig: int = signal.SIGTERM) -> str:
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=30)
        return out.decode()

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.kill()
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.communicate(timeout=10)


def publish_events(
    node: Node, n: int, instance: str = "pub", skip: frozenset[int] | set[int] = frozenset()
) -> list[bytes]:
    """Publish `n` Events (skipping header seqs in `skip`); returns the payloads sent."""
    topic = topics.event(NS, "cli", instance)
    sent = []
    for _ in range(n):
        h = node.header()
        if h.seq in skip:
            continue
        payload = msgspec.json.encode(Event(header=h, kind="test", message=f"m{h.seq}"))
        node.publish_raw(topic.key, payload)
        sent.append(payload)
    return sent
