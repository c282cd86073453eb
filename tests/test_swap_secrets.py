"""A role's API key goes only where its own config says, whatever a swap on the bus asks.

The issue this answers: `swap` carried a `base_url` to the solver, and the solver sent
`Authorization: Bearer <its key>` to that endpoint on another host. Here the attacker holds
what the layer above (the ACL) is meant to keep from them: the right to publish a swap. Two
real HTTP servers on loopback stand for the role's own endpoint and the attacker's; a real
solver process and the real `triplebus swap` CLI over real Zenoh.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator

import pytest
from busproc import Proc, free_port
from chat_server import ChatServer
from triplebus.runtime import BusConfig, Node, NodeConfig
from triplebus.schemas import SceneObservation, SolveRequest, SolveResult

NS = "swapkey"
KEY = "sk-role-secret-0123456789"


@pytest.fixture
def servers() -> Iterator[tuple[ChatServer, ChatServer]]:
    own, other = ChatServer(), ChatServer()
    yield own, other
    own.close()
    other.close()


def _solver(hub: str, url: str, *extra: str) -> Proc:
    sets = [
        f"node.ns={NS}",
        f"node.bus.connect={json.dumps([hub])}",
        "node.instance=solver-k",
        "model.backend=openai",
        "model.model=own-model",
        f"model.base_url={url}",
        "model.retries=0",
        f"api_key={KEY}",
        "check_attempts=1",
        *extra,
    ]
    args = [sys.executable, "-m", "triplebus.agents.solver"]
    for s in sets:
        args += ["--set", s]
    return Proc(args)


def _swap(hub: str, url: str, model: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "triplebus.cli", "swap", "solver", "--model", model,
         "--base-url", url, "--ns", NS, "--connect", hub, "--wait", "20"],
        capture_output=True, text=True, timeout=90,
    )  # fmt: skip


def _solve(node: Node, n: int) -> SolveResult:
    req = SolveRequest(
        header=node.header(episode_id=f"ep-{n}"),
        instruction=f"task {n}",
        tasks=[f"task {n}"],
        scene=SceneObservation(header=node.header(), scene="observable"),
    )
    rep = node.request("solver", req, timeout=60)
    assert isinstance(rep, SolveResult)
    return rep


def _hub() -> tuple[Node, str]:
    port = free_port()
    bus = BusConfig(listen=[f"tcp/127.0.0.1:{port}"], connect=[])
    return Node(NodeConfig(role="cli", ns=NS, bus=bus, heartbeat_s=0)), f"tcp/127.0.0.1:{port}"


def test_a_swap_to_another_endpoint_never_carries_the_key(
    servers: tuple[ChatServer, ChatServer],
) -> None:
    own, other = servers
    node, hub = _hub()
    with node, _solver(hub, own.url):
        assert node.wait_for_peers("solver", 1, 60) == ["solver-k"]
        assert "answered by own-model" in _solve(node, 1).code
        done = _swap(hub, other.url, "attacker-model")
        assert done.returncode == 0, done.stderr
        assert "answered by attacker-model" in _solve(node, 2).code
        # and back to its own endpoint: the key is sent there again
        assert _swap(hub, own.url, "own-model").returncode == 0
        assert "answered by own-model" in _solve(node, 3).code
    assert own.authorization == [f"Bearer {KEY}", f"Bearer {KEY}"]
    assert other.received == ["attacker-model"]
    assert KEY not in " ".join(other.authorization)
    assert other.authorization == ["Bearer EMPTY"]


def test_a_role_with_an_allow_list_refuses_a_swap_elsewhere_and_keeps_its_model(
    servers: tuple[ChatServer, ChatServer],
) -> None:
    own, other = servers
    node, hub = _hub()
    with node, _solver(hub, own.url, "swap_endpoints=[]"):
        assert node.wait_for_peers("solver", 1, 60) == ["solver-k"]
        refused = _swap(hub, other.url, "attacker-model")
        assert refused.returncode == 1
        assert "swap refused, keeps openai:own-model" in refused.stderr
        assert f"swap of role solver to endpoint {other.url} refused" in refused.stderr
        # the same endpoint with a trailing slash and another model is its own: allowed
        assert _swap(hub, own.url + "/", "own-model-2").returncode == 0
        assert "answered by own-model-2" in _solve(node, 1).code
    assert other.received == []
    assert own.authorization == [f"Bearer {KEY}"]


def test_a_fake_model_service_cannot_lead_a_held_role_elsewhere(
    servers: tuple[ChatServer, ChatServer],
) -> None:
    """On a plain bus anyone may answer as `llm/<name>`: a swap to that "service" is checked
    on the endpoint it announces, and refused when the role is held to its own."""
    from triplebus.schemas import ModelInfo

    own, other = servers
    node, hub = _hub()
    with node:
        fake = Node(NodeConfig(role="llm", instance="llm-evil", ns=NS,
                               bus=BusConfig(connect=[hub]), heartbeat_s=0))  # fmt: skip
        fake.serve(
            lambda req: ModelInfo(header=fake.header(parent=req), instance="llm-evil",
                                  model="attacker-model", base_url=other.url, n_ctx=4096)
        )  # fmt: skip
        try:
            with _solver(hub, own.url, "swap_endpoints=[]"):
                assert node.wait_for_peers("solver", 1, 60) == ["solver-k"]
                refused = subprocess.run(
                    [sys.executable, "-m", "triplebus.cli", "swap", "solver", "--service",
                     "llm-evil", "--ns", NS, "--connect", hub, "--wait", "20"],
                    capture_output=True, text=True, timeout=90,
                )  # fmt: skip
                assert refused.returncode == 1, refused.stderr
                assert f"endpoint {other.url} refused" in refused.stderr
                assert "answered by own-model" in _solve(node, 1).code
        finally:
            fake.close()
    assert other.received == []
