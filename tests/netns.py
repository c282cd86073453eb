"""Three hosts for multi-host tests: network namespaces made (and removed) by the test.

A router host, a roles host and a sim host; the roles and sim hosts are each linked to the
router host by a veth pair, with addresses from 198.18.0.0/15 (reserved for network testing)
that exist only on those links. A process runs on a host through `Hosts.run(host, *cmd)`
(`ip netns exec`), and nothing reaches any network beyond these links and loopback.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass

ROUTER_A, ROLES, ROUTER_S, SIM = "198.18.1.1", "198.18.1.2", "198.18.2.1", "198.18.2.2"
"""The router host's address towards the roles host, the roles host's, the router host's
towards the sim host, the sim host's."""


def ip(*args: str) -> None:
    r = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20)
    assert r.returncode == 0, f"ip {' '.join(args)}: {r.stderr}"


@dataclass
class Hosts:
    router: str
    roles: str
    sim: str

    def run(self, host: str, *cmd: str) -> list[str]:
        return ["ip", "netns", "exec", host, *cmd]

    def link(self, host: str) -> tuple[str, str]:
        """The router host's and `host`'s ends of the link between them (to cut it)."""
        suffix = {self.roles: "a", self.sim: "s"}[host]
        tag = self.router.removesuffix("r")
        return f"{tag}r{suffix}", f"{tag}{suffix}r"


@contextlib.contextmanager
def three_hosts(prefix: str = "tb") -> Iterator[Hosts]:
    assert os.geteuid() == 0, "multi-host tests need network namespaces (root): run as root"
    tag = f"{prefix}{os.getpid() % 100000}"
    h = Hosts(f"{tag}r", f"{tag}a", f"{tag}s")
    made: list[str] = []
    try:
        for ns in (h.router, h.roles, h.sim):
            ip("netns", "add", ns)
            made.append(ns)
            ip("-n", ns, "link", "set", "lo", "up")
        for host, near, far, suffix in ((h.roles, ROUTER_A, ROLES, "a"),
                                        (h.sim, ROUTER_S, SIM, "s")):  # fmt: skip
            r_end, h_end = f"{tag}r{suffix}", f"{tag}{suffix}r"
            ip("link", "add", r_end, "type", "veth", "peer", "name", h_end)
            ip("link", "set", r_end, "netns", h.router)
            ip("link", "set", h_end, "netns", host)
            ip("-n", h.router, "addr", "add", f"{near}/30", "dev", r_end)
            ip("-n", host, "addr", "add", f"{far}/30", "dev", h_end)
            ip("-n", h.router, "link", "set", r_end, "up")
            ip("-n", host, "link", "set", h_end, "up")
        yield h
    finally:
        for ns in made:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=20)
