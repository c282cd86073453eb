"""Fixtures: a hub node in the test process and recorder subprocesses on loopback Zenoh."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

# pytest runs with --import-mode=importlib: make the (uniquely named) helper module importable.
sys.path.insert(0, str(Path(__file__).parent))

from recorder_testkit import NS, Recorders, free_port
from triplebus.runtime import BusConfig, Node, NodeConfig


@pytest.fixture
def hub_port() -> int:
    return free_port()


@pytest.fixture
def hub(hub_port: int) -> Iterator[Node]:
    """A node that listens on a free loopback port; the processes under test connect to it."""
    cfg = NodeConfig(
        role="cli",
        ns=NS,
        instance="hub",
        bus=BusConfig(listen=[f"tcp/127.0.0.1:{hub_port}"], connect=[]),
        heartbeat_s=0,
    )
    node = Node(cfg)
    try:
        yield node
    finally:
        node.close()


@pytest.fixture
def recorders(tmp_path: Path, hub_port: int, hub: Node) -> Iterator[Recorders]:
    """Start recorder subprocesses; every one is killed at teardown."""
    r = Recorders(tmp_path, hub_port, hub)
    try:
        yield r
    finally:
        r.close()
