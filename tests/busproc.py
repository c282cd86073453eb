"""Helpers for tests that run real triplebus processes on loopback Zenoh."""

from __future__ import annotations

import json
import os
import queue
import socket
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import msgspec
from triplebus.runtime import BusConfig

PEER = Path(__file__).with_name("peer_proc.py")
GATE = Path(__file__).with_name("gate_proc.py")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Proc:
    """A child process whose stdout lines are collected on a thread (bounded waits only)."""

    def __init__(self, args: list[str], env: dict[str, str] | None = None) -> None:
        self.popen = subprocess.Popen(
            args,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, **(env or {}), "PYTHONUNBUFFERED": "1"},
        )
        self.lines: queue.Queue[str] = queue.Queue()
        self.stderr: list[str] = []
        self._readers = [
            threading.Thread(target=self._pump, daemon=True),
            threading.Thread(target=self._pump_err, daemon=True),
        ]
        for t in self._readers:
            t.start()

    def _pump(self) -> None:
        assert self.popen.stdout is not None
        for line in self.popen.stdout:
            self.lines.put(line.rstrip("\n"))

    def _pump_err(self) -> None:
        assert self.popen.stderr is not None
        for line in self.popen.stderr:
            self.stderr.append(line)

    def expect(self, predicate: Any, timeout: float = 15.0) -> str:
        """Wait (bounded) for a stdout line satisfying `predicate` (a str means 'contains')."""
        import time

        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(
                    f"no matching line within {timeout} s; stderr:\n{''.join(self.stderr)[-2000:]}"
                )
            try:
                line = self.lines.get(timeout=min(left, 0.2))
            except queue.Empty:
                if self.popen.poll() is not None and self.lines.empty():
                    raise RuntimeError(
                        f"process exited ({self.popen.returncode}) before the line; stderr:\n"
                        f"{''.join(self.stderr)[-2000:]}"
                    ) from None
                continue
            if (predicate in line) if isinstance(predicate, str) else predicate(line):
                return line

    def __enter__(self) -> Proc:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def stop(self) -> int:
        """Close stdin (the child's stop signal), wait bounded, kill if needed, close pipes."""
        if self.popen.poll() is None:
            assert self.popen.stdin is not None
            self.popen.stdin.close()
            # Not every child reads stdin (the router does not): then SIGTERM, then SIGKILL.
            for step in (self.popen.terminate, self.popen.kill):
                try:
                    self.popen.wait(3)
                    break
                except subprocess.TimeoutExpired:
                    step()
        code = self.popen.wait(10)
        for t in self._readers:
            t.join(5)
        for f in (self.popen.stdin, self.popen.stdout, self.popen.stderr):
            if f is not None and not f.closed:
                f.close()
        return code

    def send(self, line: str) -> None:
        """Write one line to the child's stdin (`gate_proc.py` opens its gate on "open")."""
        assert self.popen.stdin is not None
        self.popen.stdin.write(line + "\n")
        self.popen.stdin.flush()

    def kill9(self) -> None:
        self.popen.kill()
        self.popen.wait(10)


def peer(mode: str, role: str, instance: str, bus: BusConfig) -> Proc:
    return Proc(
        [sys.executable, str(PEER), mode, role, instance, msgspec.json.encode(bus).decode()]
    )


def gated_sim(instance: str, bus: BusConfig, max_queued_per_sender: int = 32) -> Proc:
    """A sim whose code "block" holds its one handler thread until `proc.send("open")`."""
    bus_json = msgspec.json.encode(bus).decode()
    return Proc([sys.executable, str(GATE), instance, bus_json, str(max_queued_per_sender)])


def jline(line: str) -> dict[str, Any]:
    return dict(json.loads(line))
