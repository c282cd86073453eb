"""Sim workers as real processes on Zenoh: parallel, exactly once, and a worker killed with
SIGKILL mid-request whose request is re-run on another worker instead of being lost."""

from __future__ import annotations

import threading
from collections import Counter
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from triplebus.runtime import Node
from triplebus.runtime.deployment import Deployment, DeploymentConfig, ProcSpec, free_hub
from triplebus.schemas import ExecuteRequest, ExecuteResult, Status, topics

pytestmark = pytest.mark.slow

CODE = "pri.grab('red_block')\npri.move_gripper_orientation('left', 0.05)\n"
# Long enough in simulated motion that a kill lands while it runs.
SLOW = (
    "\n".join(
        [
            "for i in range(150):",
            "    pri.move_gripper_orientation('left', 0.05)",
            "    pri.move_gripper_orientation('right', 0.05)",
        ]
    )
    + "\n"
)


@pytest.fixture
def workers(tmp_path: Path) -> Iterator[tuple[Deployment, Node]]:
    cfg = DeploymentConfig(
        ns="simw", hub=free_hub(), run_dir=str(tmp_path), processes=[ProcSpec(role="sim", count=2)]
    )
    dep = Deployment(cfg)
    with dep.controller() as node:
        dep.start()
        try:
            dep.wait_ready(node)
            yield dep, node
        finally:
            dep.stop()
    assert dep.alive() == []


def _replies(node: Node) -> Counter[str]:
    """Distinct answers per request id (a cached reply re-delivered keeps its msg_id)."""
    seen: Counter[str] = Counter()
    ids: set[str] = set()
    lock = threading.Lock()

    def count(msg: ExecuteResult) -> None:
        with lock:
            if msg.header.msg_id not in ids:
                ids.add(msg.header.msg_id)
                seen[msg.header.parent_id] += 1

    node.subscribe(topics.rpc_reply_pattern(node.ns, "sim"), count)
    return seen


def test_parallel_requests_each_handled_exactly_once(workers: tuple[Deployment, Node]) -> None:
    _, node = workers
    seen = _replies(node)

    def run(i: int) -> ExecuteResult:
        rep = node.request("sim", ExecuteRequest(header=node.header(), code=CODE), timeout=120)
        assert isinstance(rep, ExecuteResult)
        return rep

    with ThreadPoolExecutor(4) as pool:
        results = list(pool.map(run, range(8)))
    assert all(r.ok for r in results), [r.error_message for r in results if not r.ok]
    assert {r.worker for r in results} == {"sim-0", "sim-1"}
    assert all(seen[r.header.parent_id] == 1 for r in results)
    # Same program, fresh scene each time: the same final state on both workers.
    finals = {
        tuple(round(v, 3) for v in r.final_state.objects["red_block"].position)
        for r in results
        if r.final_state
    }
    assert len(finals) == 1


def test_worker_killed_mid_request_is_rerun_elsewhere(workers: tuple[Deployment, Node]) -> None:
    dep, node = workers
    busy: list[str] = []
    got_busy = threading.Event()

    def on_status(st: Status) -> None:
        if st.role == "sim" and st.in_flight > 0 and not busy:
            busy.append(st.instance)
            got_busy.set()

    node.subscribe(topics.Topic(f"triplebus/{node.ns}/status/sim/*", Status), on_status)
    box: list[object] = []
    req = ExecuteRequest(header=node.header(), code=SLOW, timeout_s=120)

    def ask() -> None:
        try:
            box.append(node.request("sim", req, timeout=120, failover=1))
        except Exception as exc:  # collected for the assertion
            box.append(exc)

    t = threading.Thread(target=ask)
    t.start()
    # Readiness: the worker's own heartbeat says it is running our request.
    assert got_busy.wait(30), "no sim worker reported the request in flight"
    dep.kill(busy[0])
    t.join(180)
    assert box and isinstance(box[0], ExecuteResult), box
    rep = box[0]
    assert rep.ok and rep.worker != busy[0]
    assert rep.header.parent_id.startswith(req.header.msg_id + ".")  # one id on both workers


# The first steps of the escape a review found (object arrays reinterpreted as raw memory, then
# a fake array over all memory, then the real builtins): sent to a running triplebus-sim the
# way any bus client can. The reply said ok=True before the policy process existed.
ESCAPE = """
holder = np.zeros(4, dtype='O')
raw = np.ndarray((4,), dtype=np.int64, buffer=holder)
raw[0] = 0
"""


def test_an_escape_sent_on_the_bus_is_refused_and_every_reply_says_what_isolates(
    workers: tuple[Deployment, Node],
) -> None:
    _, node = workers
    rep = node.request("sim", ExecuteRequest(header=node.header(), code=ESCAPE), timeout=60)
    assert isinstance(rep, ExecuteResult) and not rep.ok
    assert rep.error_kind == "rejected" and "dtype=" in rep.error_message
    ok = node.request("sim", ExecuteRequest(header=node.header(), code=CODE), timeout=60)
    assert isinstance(ok, ExecuteResult) and ok.ok
    assert ok.isolation.startswith("namespaces (pid, mount, net, ipc, uts")
    assert "seccomp" in ok.isolation and "UNSAFE" not in ok.isolation
