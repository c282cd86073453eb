"""Two hosts in network namespaces made by the test: a router in one, a client in the other.

Addresses are from 198.18.0.0/15 (reserved for network testing), only ever assigned to the
veth pair this test creates and removes.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator

import pytest
from busproc import PEER, Proc, jline
from triplebus.runtime import BusConfig

A_ADDR, B_ADDR = "198.18.0.1", "198.18.0.2"


def _ip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20)


@pytest.fixture
def hosts() -> Iterator[tuple[str, str]]:
    tag = f"tb{os.getpid() % 100000}"
    a, b = f"{tag}a", f"{tag}b"
    probe = _ip("netns", "add", a) if os.geteuid() == 0 else None
    if probe is None or probe.returncode != 0:
        reason = "not root" if probe is None else probe.stderr.strip()
        print(f"SKIP reason: network namespaces not permitted here: {reason}")
        pytest.skip(f"network namespaces not permitted here: {reason}")
    try:
        steps = [
            ("netns", "add", b),
            ("link", "add", f"{tag}va", "type", "veth", "peer", "name", f"{tag}vb"),
            ("link", "set", f"{tag}va", "netns", a),
            ("link", "set", f"{tag}vb", "netns", b),
            ("-n", a, "addr", "add", f"{A_ADDR}/30", "dev", f"{tag}va"),
            ("-n", b, "addr", "add", f"{B_ADDR}/30", "dev", f"{tag}vb"),
            ("-n", a, "link", "set", f"{tag}va", "up"),
            ("-n", b, "link", "set", f"{tag}vb", "up"),
            ("-n", a, "link", "set", "lo", "up"),
            ("-n", b, "link", "set", "lo", "up"),
        ]
        for step in steps:
            r = _ip(*step)
            assert r.returncode == 0, f"ip {' '.join(step)}: {r.stderr}"
        yield a, b
    finally:
        _ip("netns", "del", a)
        _ip("netns", "del", b)


def _in(ns: str, *cmd: str) -> list[str]:
    return ["ip", "netns", "exec", ns, *cmd]


def test_router_in_one_namespace_client_in_the_other(hosts: tuple[str, str]) -> None:
    a, b = hosts
    import msgspec

    router = Proc(
        _in(a, sys.executable, "-m", "triplebus.cli", "router", "--listen", f"tcp/{A_ADDR}:7447")
    )
    procs = [router]
    try:
        router.expect("listening on", 20)
        client = BusConfig(mode="client", listen=[], connect=[f"tcp/{A_ADDR}:7447"])
        bus = msgspec.json.encode(client).decode()
        sim = Proc(_in(b, sys.executable, str(PEER), "serve", "sim", "hostb", bus))
        procs.append(sim)
        sim.expect("READY", 20)
        asker = Proc(_in(a, sys.executable, str(PEER), "ask", "cli", "hosta", bus))
        procs.append(asker)
        reply = jline(asker.expect("reply_from", 30))
        assert reply == {"reply_from": "hostb", "ok": True}
        sim.expect("handled", 10)
    finally:
        for p in procs:
            p.stop()
