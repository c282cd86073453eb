"""The access table is enough for the real system: every role as a client of the secure router
with its own identity runs an episode end to end, an operator swaps the solver's model, and
the recorder records all of it (issue 16, deliverable 1). A grant the roles need and the
table lacks fails here, whatever the matrix says."""

from __future__ import annotations

import threading
from pathlib import Path

import msgspec
import pytest
from busproc import Proc, free_port
from triplebus.runtime import Node, NodeConfig, load_config
from triplebus.runtime.access import default_identities
from triplebus.runtime.deployment import Deployment, DeploymentConfig, ProcSpec, submit
from triplebus.runtime.pki import make_pki
from triplebus.schemas import ModelConfig, RoleConfig, RoleConfigAck, topics

pytestmark = pytest.mark.slow

NS = "sec"
ROLES = ("recorder", "sim", "library", "simplifier", "solver", "summarizer", "supervisor")


def test_an_episode_a_swap_and_the_recording_on_the_secure_bus(tmp_path: Path) -> None:
    import sys

    ep = f"tls/127.0.0.1:{free_port()}"
    pki = make_pki(tmp_path / "pki", default_identities(), listen=[ep], connect=[ep])

    def bus(name: str) -> str:
        return msgspec.json.encode(load_config(NodeConfig, pki.node_file(name)).bus).decode()

    cfg = DeploymentConfig(
        ns=NS,
        run_dir=str(tmp_path / "run"),
        processes=[ProcSpec(role=r, set=[f"node.bus={bus(r)}"]) for r in ROLES],
    )
    router = Proc([sys.executable, "-m", "triplebus.cli", "router",
                   "--config", str(pki.directory / "router.json5")])  # fmt: skip
    dep = Deployment(cfg)
    try:
        router.expect("listening on", 30)
        operator = load_config(NodeConfig, pki.node_file("operator"), [f"ns={NS}", "heartbeat_s=0"])
        with Node(operator) as node:
            dep.start()
            dep.wait_ready(node)
            res = submit(node, "Close the gripper.", timeout=120)
            assert res.outcome == "executed", res.error
            assert "gripper_ctrl('close')" in res.code
            # Swap the solver's model, as `triplebus swap` does: a control message, an ack.
            acks: list[RoleConfigAck] = []
            got = threading.Event()
            node.subscribe(
                topics.Topic(f"triplebus/{NS}/control/solver/*/ack", RoleConfigAck),
                lambda a: (acks.append(a), got.set()),
            )
            model = ModelConfig(backend="rules", model="rules-v1", temperature=0.5)
            swap = RoleConfig(header=node.header(), role="solver", model=model)
            for _ in range(50):  # until the ack subscription has reached the router
                node.publish(topics.control(NS, "solver"), swap)
                if got.wait(0.2):
                    break
            assert acks and acks[0].current.temperature == 0.5
    finally:
        dep.stop()
        router.stop()
    from mcap.reader import make_reader

    keys: set[str] = set()
    for path in (tmp_path / "run").glob("*.mcap"):
        with path.open("rb") as f:
            keys |= {ch.topic for _s, ch, _m in make_reader(f).iter_messages()}
    for part in ("/episode/result", "/rpc/supervisor/", "/rpc/sim/", "/rpc/solver/", "/llm/",
                 "/control/solver", "/status/sim/", "/status/solver/"):  # fmt: skip
        assert any(part in k for k in keys), (part, sorted(keys))
