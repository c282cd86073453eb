"""A whole deployment with the recorder as the Zenoh router: episodes run and are recorded."""

from __future__ import annotations

from pathlib import Path

import pytest
from triplebus.runtime import ConfigError, load_config
from triplebus.runtime.deployment import Deployment, DeploymentConfig, ProcSpec, free_hub, submit
from triplebus.schemas import EpisodeResult
from triplebus.services.recorder import read_messages

pytestmark = pytest.mark.slow

ROLES = ("recorder", "sim", "library", "simplifier", "solver", "summarizer", "supervisor")


def test_episode_runs_through_the_recording_router_and_is_recorded(tmp_path: Path) -> None:
    cfg = DeploymentConfig(
        ns="routed", hub=free_hub(), run_dir=str(tmp_path), topology="recording-router",
        processes=[ProcSpec(role=r) for r in ROLES],
    )  # fmt: skip
    dep = Deployment(cfg, {"supervisor": ["learn=false"]})
    with dep.controller() as node:
        # The controller is a client of the recorder, not a peer of anyone.
        assert len(list(node.session.info.routers_zid())) == 1
        assert list(node.session.info.peers_zid()) == []
        dep.start()
        try:
            dep.wait_ready(node)
            res = submit(node, "pick up the red block", task_id="routed-1", timeout=120)
        finally:
            dep.stop()
    assert dep.alive() == []
    assert res.outcome == "executed", res
    (mcap,) = tmp_path.glob("*.mcap")
    logged = list(read_messages(mcap))
    msgs = [m for _, _, m in logged]
    # The result, once: the supervisor's reply to the submission.
    results = [(key, m.task_id) for key, _, m in logged if isinstance(m, EpisodeResult)]
    assert results == [("triplebus/routed/rpc/supervisor/supervisor-0/rep", "routed-1")], results
    senders = {m.header.sender.rsplit("-", 1)[0] for m in msgs}
    # Every client's traffic went through the router, so every role is in the log.
    assert {"sim", "library", "simplifier", "solver", "supervisor"} <= senders, senders


def test_recording_router_topology_needs_exactly_one_recorder(tmp_path: Path) -> None:
    bad = tmp_path / "up.toml"
    bad.write_text('topology = "recording-router"\n[[processes]]\nrole = "solver"\n')
    with pytest.raises(ConfigError, match="exactly one recorder"):
        load_config(DeploymentConfig, str(bad))
