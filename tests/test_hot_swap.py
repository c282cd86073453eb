"""Hot swap of a live solver process's model, and draining one instance for another.

Real processes, real Zenoh on loopback, a real HTTP chat server. Every request must be
answered exactly once; in-flight requests by the old model, later ones by the new. The chat
server holds the old model's requests until the test releases them, so "in flight" is a
state the test controls, not a guess about how fast a process starts.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import pytest
from busproc import Proc, free_port
from chat_server import ChatServer
from triplebus.runtime import BusConfig, Node, NodeConfig
from triplebus.schemas import ModelInfo, SceneObservation, SolveRequest, SolveResult, Status, topics

NS = "swap"


@pytest.fixture
def chat() -> Iterator[ChatServer]:
    server = ChatServer(held={"old-model"})
    yield server
    server.close()


def _solver(hub: str, instance: str, url: str, model: str, *extra: str) -> Proc:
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
        *extra,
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


class _Watch:
    """Distinct answers per request id, and the latest heartbeat of each solver instance.

    A reply re-delivered with its own msg_id (a request re-sent after a false death alarm is
    answered from the reply cache) is the same answer; a second *handling* would carry a new
    msg_id and be counted, and would show in the instance's `handled` count."""

    def __init__(self, node: Node) -> None:
        self.replies: Counter[str] = Counter()
        self.status: dict[str, Status] = {}
        self._ids: set[str] = set()
        self.cond = threading.Condition()
        node.subscribe(topics.rpc_reply_pattern(NS, "solver"), self._reply)
        node.subscribe(topics.status_pattern(NS, "solver"), self._status)

    def _reply(self, msg: SolveResult) -> None:
        with self.cond:
            if msg.header.msg_id not in self._ids:
                self._ids.add(msg.header.msg_id)
                self.replies[msg.header.parent_id] += 1
                self.cond.notify_all()

    def _status(self, msg: Status) -> None:
        with self.cond:
            self.status[msg.instance] = msg
            self.cond.notify_all()

    def wait(self, what: str, ok: Callable[[], bool], timeout: float = 30) -> None:
        with self.cond:
            assert self.cond.wait_for(ok, timeout), f"{what}; heartbeats: {self.status}"

    def settle(self, ids: list[str], handled: dict[str, int]) -> None:
        """Wait (bounded) until every id has a reply and each live instance in `handled`
        says in a heartbeat that it is idle after handling at least that many requests; then
        check each was handled once. A request handled twice shows in `handled` before its
        second reply arrives."""
        self.wait("a request was never answered", lambda: all(self.replies[i] for i in ids))

        def idle() -> bool:
            return all(
                (st := self.status.get(inst)) is not None and st.in_flight == 0 and st.handled >= n
                for inst, n in handled.items()
            )

        self.wait("an instance never reported itself idle", idle)
        assert {inst: self.status[inst].handled for inst in handled} == handled
        assert all(self.replies[i] == 1 for i in ids), self.replies


def test_swap_while_requests_are_in_flight(chat: ChatServer) -> None:
    port = free_port()
    hub = f"tcp/127.0.0.1:{port}"
    with Node(
        NodeConfig(role="cli", ns=NS, bus=BusConfig(listen=[hub], connect=[]), heartbeat_s=0)
    ) as node:
        solver = _solver(hub, "solver-a", chat.url, "old-model")
        try:
            assert node.wait_for_peers("solver", 1, 30) == ["solver-a"]
            watch = _Watch(node)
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
                new = [f.result(60) for f in after]
                # Later requests were answered by the new model while the old one still held
                # the first three.
                assert not any(f.done() for f in before)
                chat.release("old-model")
                old = [f.result(60) for f in before]
            assert all("answered by old-model" in r.code for r in old)
            assert all("answered by new-model" in r.code for r in new)
            assert {r.model for r in old} == {"openai:old-model"} and {r.model for r in new} == {
                "openai:new-model"
            }
            ids = [r.header.parent_id for r in old + new]
            assert len(set(ids)) == 6
            watch.settle(ids, {"solver-a": 6})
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
            watch = _Watch(node)
            with ThreadPoolExecutor(4) as pool:
                in_flight = [pool.submit(_ask, node, i) for i in range(2)]
                assert chat.wait_received(2)
                second = _solver(hub, "solver-b", chat.url, "new-model")
                assert sorted(node.wait_for_peers("solver", 2, 30)) == ["solver-a", "solver-b"]
                drain = pool.submit(_cli, hub, "drain", "solver", "solver-a")
                # The first instance drains with both requests still held on the old model.
                watch.wait(
                    "solver-a never said it was draining two requests",
                    lambda: (
                        (st := watch.status.get("solver-a")) is not None
                        and (st.state, st.in_flight) == ("draining", 2)
                    ),
                )
                chat.release("old-model")
                old = [f.result(60) for f in in_flight]
                drained = drain.result(90)
                assert drained.returncode == 0, drained.stdout + drained.stderr
                assert "solver/solver-a: drained" in drained.stdout
                assert node.peers("solver") == ["solver-b"]
            assert all("old-model" in r.code for r in old)  # finished on the drained instance
            assert first.popen.wait(30) == 0  # it left by itself once idle
            later = [_ask(node, 20 + i) for i in range(3)]
            assert all("new-model" in r.code for r in later)
            ids = [r.header.parent_id for r in old + later]
            watch.settle(ids, {"solver-b": 3})
        finally:
            first.stop()
            if second is not None:
                second.stop()


def test_swap_to_a_model_service_by_its_name(chat: ChatServer) -> None:
    """`triplebus swap solver --service llm-x`: the solver asks the service over the bus for
    its endpoint and model (here a stand-in announcing the chat server) and uses them."""
    port = free_port()
    hub = f"tcp/127.0.0.1:{port}"
    bus = BusConfig(listen=[hub], connect=[])
    with Node(NodeConfig(role="cli", ns=NS, bus=bus, heartbeat_s=0)) as node:
        service = Node(
            NodeConfig(
                role="llm", instance="llm-x", ns=NS, bus=BusConfig(connect=[hub]), heartbeat_s=0
            )
        )
        service.serve(
            lambda req: ModelInfo(
                header=service.header(parent=req),
                instance="llm-x",
                model="served-model",
                base_url=chat.url,
                n_ctx=4096,
            )
        )
        solver = _solver(hub, "solver-a", chat.url, "old-model")
        try:
            assert node.wait_for_peers("solver", 1, 30) == ["solver-a"]
            swap = _cli(hub, "swap", "solver", "--service", "llm-x")
            assert swap.returncode == 0, swap.stderr
            assert "openai:old-model -> openai:served-model" in swap.stdout
            assert "answered by served-model" in _ask(node, 1).code
            nothing = _cli(hub, "swap", "solver")
            assert nothing.returncode == 2 and "--service" in nothing.stderr
        finally:
            solver.stop()
            service.close()


def test_a_swapped_model_survives_a_restart_of_the_role(chat: ChatServer, tmp_path: Any) -> None:
    """Killed and started again with its config (which names the old model), the instance
    resumes on the model the swap gave it; another instance's state is its own."""
    chat.release("old-model")
    port = free_port()
    hub = f"tcp/127.0.0.1:{port}"
    state = f"state_dir={tmp_path / 'state'}"
    with Node(
        NodeConfig(role="cli", ns=NS, bus=BusConfig(listen=[hub], connect=[]), heartbeat_s=0)
    ) as node:
        with _solver(hub, "solver-a", chat.url, "old-model", state) as first:
            assert node.wait_for_peers("solver", 1, 30) == ["solver-a"]
            swap = _cli(hub, "swap", "solver", "--model", "new-model", "--base-url", chat.url)
            assert swap.returncode == 0, swap.stderr
            first.popen.kill()  # a crash, not a clean stop
            first.popen.wait(30)
        deadline = time.monotonic() + 30
        while node.peers("solver") and time.monotonic() < deadline:
            time.sleep(0.05)
        assert node.peers("solver") == []
        with _solver(hub, "solver-a", chat.url, "old-model", state) as again:
            assert node.wait_for_peers("solver", 1, 30) == ["solver-a"]
            assert "answered by new-model" in _ask(node, 1).code
            assert "resuming the model a swap gave this instance" in "".join(again.stderr)
        deadline = time.monotonic() + 30
        while node.peers("solver") and time.monotonic() < deadline:
            time.sleep(0.05)
        with _solver(hub, "solver-b", chat.url, "old-model", state):
            assert node.wait_for_peers("solver", 1, 30) == ["solver-b"]
            assert "answered by old-model" in _ask(node, 2).code
        # A kept model that no longer resolves (a model service gone) never keeps the role
        # from starting: it starts on its config's model and says why.
        kept = tmp_path / "state" / NS / "solver" / "solver-c.model.json"
        kept.parent.mkdir(parents=True, exist_ok=True)
        kept.write_text(json.dumps({"backend": "openai", "service": "llm-gone", "timeout_s": 1}))
        deadline = time.monotonic() + 30
        while node.peers("solver") and time.monotonic() < deadline:
            time.sleep(0.05)
        with _solver(hub, "solver-c", chat.url, "old-model", state) as third:
            assert node.wait_for_peers("solver", 1, 60) == ["solver-c"]
            assert "answered by old-model" in _ask(node, 3).code
            assert "starting on the config's model" in "".join(third.stderr)
