"""Hot swap of a live solver process's model, and draining one instance for another.

Real processes, real Zenoh on loopback, a real HTTP chat server. Every request must be
answered exactly once; in-flight requests by the old model, later ones by the new.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor

import pytest
from busproc import Proc, free_port
from chat_server import ChatServer
from triplebus.runtime import BusConfig, Node, NodeConfig
from triplebus.schemas import SceneObservation, SolveRequest, SolveResult, topics

NS = "swap"


@pytest.fixture
def chat() -> Iterator[ChatServer]:
    server = ChatServer({"old-model": 1.5, "new-model": 0.0})
    yield server
    server.close()


def _solver(hub: str, instance: str, url: str, model: str) -> Proc:
    sets = [
        f"node.ns={NS}",
        f"node.bus.connect={json.dumps([hub])}",
        f"node.instance={instance}",
        "model.backend=openai",
        f"model.model={model}",
        f"model.base_url={url}",
        "model.retries=0",
        "concurrency=4",
        "check_attempts=1",
    ]
    args = [sys.executable, "-m", "triplebus.agents.solver"]
    for s in sets:
        args += ["--set", s]
    return Proc(args)


def _cli(hub: str, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "triplebus.cli", *args, "--ns", NS, "--connect", hub],
        capture_output=True,
        text=True,
        timeout=60,
    )


def _ask(node: Node, n: int) -> SolveResult:
    req = SolveRequest(
        header=node.header(episode_id=f"ep-{n}"),
        instruction=f"task {n}",
        tasks=[f"task {n}"],
        scene=SceneObservation(header=node.header(), scene="observable"),
    )
    rep = node.request("solver", req, timeout=30, failover=1)
    assert isinstance(rep, SolveResult)
    return rep


def _replies_counter(node: Node) -> Counter[str]:
    """Distinct answers per request id. A reply re-delivered with its own msg_id (a request
    re-sent after a false death alarm is answered from the reply cache) is the same answer;
    a second *handling* would carry a new msg_id and be counted."""
    seen: Counter[str] = Counter()
    ids: set[str] = set()
    lock = threading.Lock()

    def count(msg: SolveResult) -> None:
        with lock:
            if msg.header.msg_id not in ids:
                ids.add(msg.header.msg_id)
                seen[msg.header.parent_id] += 1

    node.subscribe(topics.rpc_reply_pattern(NS, "solver"), count)
    return seen


def _settle(replies: Counter[str], ids: list[str]) -> None:
    """The counting subscription runs on its own thread: wait (bounded) until it has seen a
    reply for every id, then a little longer so a duplicate would be counted too."""
    deadline = time.monotonic() + 10
    while not all(replies[i] for i in ids) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)  # a second reply to any request would arrive within this window


def test_swap_while_requests_are_in_flight(chat: ChatServer) -> None:
    port = free_port()
    hub = f"tcp/127.0.0.1:{port}"
    with Node(
        NodeConfig(role="cli", ns=NS, bus=BusConfig(listen=[hub], connect=[]), heartbeat_s=0)
    ) as node:
        solver = _solver(hub, "solver-a", chat.url, "old-model")
        try:
            assert node.wait_for_peers("solver", 1, 30) == ["solver-a"]
            replies = _replies_counter(node)
            with ThreadPoolExecutor(6) as pool:
                before = [pool.submit(_ask, node, i) for i in range(3)]
                assert chat.wait_received(3), "the old model never got the first requests"
                swap = _cli(hub, "swap", "solver", "--model", "new-model", "--base-url", chat.url)
                assert swap.returncode == 0, swap.stderr
                assert (
                    "openai:old-model -> openai:new-model (3 request(s) finishing on the old model)"
                    in swap.stdout
                )
                after = [pool.submit(_ask, node, 10 + i) for i in range(3)]
                old = [f.result(60) for f in before]
                new = [f.result(60) for f in after]
            assert all("answered by old-model" in r.code for r in old)
            assert all("answered by new-model" in r.code for r in new)
            assert {r.model for r in old} == {"openai:old-model"} and {r.model for r in new} == {
                "openai:new-model"
            }
            ids = [r.header.parent_id for r in old + new]
            _settle(replies, ids)
            assert len(set(ids)) == 6 and all(replies[i] == 1 for i in ids), replies
        finally:
            solver.stop()


def test_second_instance_with_another_model_then_drain_the_first(chat: ChatServer) -> None:
    port = free_port()
    hub = f"tcp/127.0.0.1:{port}"
    with Node(
        NodeConfig(role="cli", ns=NS, bus=BusConfig(listen=[hub], connect=[]), heartbeat_s=0)
    ) as node:
        first = _solver(hub, "solver-a", chat.url, "old-model")
        second = None
        try:
            node.wait_for_peers("solver", 1, 30)
            replies = _replies_counter(node)
            with ThreadPoolExecutor(4) as pool:
                in_flight = [pool.submit(_ask, node, i) for i in range(2)]
                assert chat.wait_received(2)
                second = _solver(hub, "solver-b", chat.url, "new-model")
                assert sorted(node.wait_for_peers("solver", 2, 30)) == ["solver-a", "solver-b"]
                drain = _cli(hub, "drain", "solver", "solver-a")
                assert drain.returncode == 0, drain.stdout + drain.stderr
                assert node.peers("solver") == ["solver-b"]
                old = [f.result(60) for f in in_flight]
            assert all("old-model" in r.code for r in old)  # finished on the drained instance
            assert first.popen.wait(30) == 0  # it left by itself once idle
            later = [_ask(node, 20 + i) for i in range(3)]
            assert all("new-model" in r.code for r in later)
            ids = [r.header.parent_id for r in old + later]
            _settle(replies, ids)
            assert all(replies[i] == 1 for i in ids), replies
        finally:
            first.stop()
            if second is not None:
                second.stop()
