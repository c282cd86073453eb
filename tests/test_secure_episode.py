"""The access table is enough for the real system: every role as a client of the secure router
with its own identity runs an episode end to end, an operator swaps the solver's model, and
the recorder records all of it (issue 16, deliverable 1). The operator uses the documented
commands (`peers`, `submit`, `swap`) with its bus config (deliverable 4). A grant the roles
need and the table lacks fails here, whatever the matrix says."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import msgspec
import pytest
from busproc import Proc, free_port
from triplebus.runtime import Node, NodeConfig, load_config
from triplebus.runtime.access import default_identities
from triplebus.runtime.cliopts import BUS_CONFIG_ENV
from triplebus.runtime.deployment import Deployment, DeploymentConfig, ProcSpec
from triplebus.runtime.pki import make_pki
from triplebus.schemas import EpisodeResult

pytestmark = pytest.mark.slow


def _cli(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "triplebus.cli", *args],
        capture_output=True,
        text=True,
        timeout=180,
        env={**os.environ, **(env or {})},
    )


NS = "sec"
ROLES = ("recorder", "sim", "library", "simplifier", "solver", "summarizer", "supervisor")


def test_an_episode_a_swap_and_the_recording_on_the_secure_bus(tmp_path: Path) -> None:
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
            # The documented commands, as an operator runs them: one bus config for all.
            op = str(pki.node_file("operator"))
            peers = _cli("peers", "--bus-config", op, "--ns", NS, "--expect", "sim",
                         "--expect", "solver", "--expect", "supervisor")  # fmt: skip
            assert peers.returncode == 0, peers.stderr
            done = _cli("submit", "Close the gripper.", "--ns", NS, "--json", "--timeout", "120",
                        env={BUS_CONFIG_ENV: op})  # fmt: skip
            assert done.returncode == 0, done.stderr
            res = msgspec.json.decode(done.stdout.strip().splitlines()[-1], type=EpisodeResult)
            assert res.outcome == "executed", res.error
            assert "gripper_ctrl('close')" in res.code
            swap = _cli("swap", "solver", "--backend", "rules", "--model", "rules-swapped",
                        "--bus-config", op, "--ns", NS)  # fmt: skip
            assert swap.returncode == 0, swap.stderr
            assert "rules:rules-v1 -> rules:rules-swapped" in swap.stdout
            again = _cli("submit", "Open the gripper.", "--ns", NS, "--json", "--timeout", "120",
                         "--bus-config", op)  # fmt: skip
            later = msgspec.json.decode(again.stdout.strip().splitlines()[-1], type=EpisodeResult)
            assert later.models["solver"] == "rules:rules-swapped"  # the swap took effect
            # Without credentials the same commands do not get on the bus.
            stranger = _cli("peers", "--connect", ep, "--mode", "client", "--ns", NS,
                            "--wait", "1")  # fmt: skip
            assert stranger.returncode == 2, (stranger.returncode, stranger.stderr)
            assert "BusError" in stranger.stderr
            assert "solver" not in stranger.stdout
    finally:
        dep.stop()
        router.stop()
    from mcap.reader import make_reader

    keys: set[str] = set()
    for path in (tmp_path / "run").glob("*.mcap"):
        with path.open("rb") as f:
            keys |= {ch.topic for _s, ch, _m in make_reader(f).iter_messages()}
    for part in ("/rpc/supervisor/", "/rpc/sim/", "/rpc/solver/", "/llm/",
                 "/control/solver", "/status/sim/", "/status/solver/"):  # fmt: skip
        assert any(part in k for k in keys), (part, sorted(keys))
