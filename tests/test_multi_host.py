"""The whole secure deployment across three hosts, started only through the documented
commands (issue 16): `triplebus certs`, `triplebus router`, `triplebus up CONFIG --host NAME`
on each host, and an operator's `peers`, `submit`, `swap` and `inspect`. Three network
namespaces made by this test (tests/netns.py); one deployment file describes all of it."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import msgspec
import pytest
from busproc import Proc
from netns import ROUTER_A, ROUTER_S, Hosts, three_hosts
from triplebus.schemas import EpisodeResult

pytestmark = pytest.mark.slow

PORT = 7447
NS = "lab"


@pytest.fixture(scope="module")
def hosts() -> Iterator[Hosts]:
    with three_hosts("tm") as h:
        yield h


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "triplebus.cli", *args]


def _deployment(tmp: Path, pki: Path) -> Path:
    f = tmp / "multi-host.toml"
    f.write_text(
        f'ns = "{NS}"\nrun_dir = "{tmp / "run"}"\npki_dir = "{pki}"\n\n'
        f'[hosts.router]\nconnect = ["tls/{ROUTER_A}:{PORT}"]\n'
        f'[hosts.roles]\nconnect = ["tls/{ROUTER_A}:{PORT}"]\n'
        f'[hosts.sim]\nconnect = ["tls/{ROUTER_S}:{PORT}"]\n\n'
        + "".join(
            f'[[processes]]\nrole = "{role}"\nhost = "{host}"\ncount = {n}\n\n'
            for role, host, n in [
                ("recorder", "router", 1),
                ("sim", "sim", 2),
                ("library", "roles", 1),
                ("simplifier", "roles", 1),
                ("solver", "roles", 1),
                ("summarizer", "roles", 1),
                ("supervisor", "roles", 1),
            ]
        )
    )
    return f


def test_a_secure_deployment_across_three_hosts(hosts: Hosts, tmp_path: Path) -> None:
    pki = tmp_path / "pki"
    made = subprocess.run(
        _cli("certs", str(pki), "--router-host", ROUTER_A, "--router-host", ROUTER_S,
             "--listen", f"tls/0.0.0.0:{PORT}", "--connect", f"tls/{ROUTER_A}:{PORT}"),
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert made.returncode == 0, made.stderr
    dep = _deployment(tmp_path, pki)
    op = str(pki / "operator.node.toml")

    def operator(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            hosts.run(hosts.router, *_cli(*args, "--bus-config", op, "--ns", NS)),
            capture_output=True, text=True, timeout=180,
        )  # fmt: skip

    procs: list[Proc] = []
    try:
        router = Proc(
            hosts.run(hosts.router, *_cli("router", "--config", str(pki / "router.json5")))
        )
        procs.append(router)
        router.expect("listening on", 60)
        for host, name in ((hosts.router, "router"), (hosts.sim, "sim"), (hosts.roles, "roles")):
            procs.append(Proc(hosts.run(host, *_cli("up", str(dep), "--host", name))))
        for p in procs[1:]:
            p.expect("triplebus up:", 180)  # each host's part is up
        health = operator("peers", "--expect", "sim=2", "--expect", "supervisor",
                          "--expect", "solver", "--expect", "recorder")  # fmt: skip
        assert health.returncode == 0, health.stderr
        done = operator("submit", "Close the gripper.", "--json", "--timeout", "120")
        assert done.returncode == 0, done.stderr
        res = msgspec.json.decode(done.stdout.strip().splitlines()[-1], type=EpisodeResult)
        assert res.outcome == "executed" and "gripper_ctrl('close')" in res.code, res.error
        swap = operator("swap", "solver", "--backend", "rules", "--model", "rules-v1",
                        "--temperature", "0.5")  # fmt: skip
        assert swap.returncode == 0, swap.stderr
        after = operator("submit", "Open the gripper.", "--json", "--timeout", "120")
        assert after.returncode == 0, after.stderr
    finally:
        for p in reversed(procs):
            p.stop()
    logs = sorted((tmp_path / "run").glob("*.mcap"))
    assert len(logs) == 1, logs
    seen = subprocess.run(_cli("inspect", str(logs[0]), "--json"), capture_output=True,
                          text=True, timeout=120)  # fmt: skip
    assert seen.returncode == 0, seen.stderr
    summary = json.loads(seen.stdout)
    assert summary["complete"]
    # the recorder on the router host saw both hosts' processes and both episodes
    assert {"sim-0", "sim-1", "solver-0", "supervisor-0"} <= set(summary["nodes"])
    episodes = {e["episode_id"]: e for e in summary["episodes"]}
    assert res.header.episode_id in episodes and len(episodes) >= 2
