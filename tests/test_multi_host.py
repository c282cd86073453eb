"""The whole secure deployment across three hosts, started only through the documented
commands (issue 16): `triplebus certs`, `triplebus router`, `triplebus up CONFIG --host NAME`
on each host, and an operator's `peers`, `submit`, `swap` and `inspect`. Three network
namespaces made by this test (tests/netns.py); one deployment file describes all of it."""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import msgspec
import pytest
from busproc import Proc
from netns import ROUTER_A, ROUTER_S, Hosts, ip, three_hosts
from triplebus.schemas import EpisodeResult
from triplebus.services.recorder import read_messages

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


@contextlib.contextmanager
def _running(hosts: Hosts, tmp: Path) -> Iterator[Callable[..., subprocess.CompletedProcess[str]]]:
    """The PKI, the router and each host's `triplebus up`, started as docs/DEPLOY.md says;
    yields how the operator runs a command (on the router host, with its bus config)."""
    pki = tmp / "pki"
    made = subprocess.run(
        _cli("certs", str(pki), "--router-host", ROUTER_A, "--router-host", ROUTER_S,
             "--listen", f"tls/0.0.0.0:{PORT}", "--connect", f"tls/{ROUTER_A}:{PORT}"),
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert made.returncode == 0, made.stderr
    dep = _deployment(tmp, pki)
    op = str(pki / "operator.node.toml")

    def operator(*args: str, timeout: float = 180) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            hosts.run(hosts.router, *_cli(*args, "--bus-config", op, "--ns", NS)),
            capture_output=True, text=True, timeout=timeout,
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
        yield operator
    finally:
        for p in reversed(procs):
            p.stop()


def _inspect(tmp: Path, sub: str = "run") -> dict[str, Any]:
    logs = sorted((tmp / sub).glob("*.mcap"))
    assert len(logs) == 1, logs
    seen = subprocess.run(_cli("inspect", str(logs[0]), "--json"), capture_output=True,
                          text=True, timeout=120)  # fmt: skip
    assert seen.returncode == 0, seen.stderr
    out: dict[str, Any] = json.loads(seen.stdout)
    return out


def _command_lines() -> str:
    out = []
    for p in Path("/proc").iterdir():
        with contextlib.suppress(OSError):
            out.append((p / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace"))
    return "\n".join(out)


def test_a_secure_deployment_across_three_hosts(hosts: Hosts, tmp_path: Path) -> None:
    with _running(hosts, tmp_path) as operator:
        # No identity's password on any process's command line (every local user reads those).
        passwords = [
            ln.split(":", 1)[1] for ln in (tmp_path / "pki" / "users.txt").read_text().split()
        ]
        lines = _command_lines()
        assert "bus_file=" in lines and not any(p in lines for p in passwords)
        health = operator("peers", "--expect", "sim=2", "--expect", "supervisor",
                          "--expect", "solver", "--expect", "recorder")  # fmt: skip
        assert health.returncode == 0, health.stderr
        done = operator("submit", "Close the gripper.", "--json", "--timeout", "120")
        assert done.returncode == 0, done.stderr
        res = msgspec.json.decode(done.stdout.strip().splitlines()[-1], type=EpisodeResult)
        assert res.outcome == "executed" and "gripper_ctrl('close')" in res.code, res.error
        swap = operator("swap", "solver", "--backend", "rules", "--model", "rules-swapped")
        assert swap.returncode == 0, swap.stderr
        assert "rules:rules-v1 -> rules:rules-swapped" in swap.stdout
        after = operator("submit", "Open the gripper.", "--json", "--timeout", "120")
        assert after.returncode == 0, after.stderr
        later = msgspec.json.decode(after.stdout.strip().splitlines()[-1], type=EpisodeResult)
        assert later.models["solver"] == "rules:rules-swapped"  # the swap took effect
    summary = _inspect(tmp_path)
    assert summary["complete"]
    # the recorder on the router host saw both hosts' processes and both episodes
    assert {"sim-0", "sim-1", "solver-0", "supervisor-0"} <= set(summary["nodes"])
    episodes = {e["episode_id"]: e for e in summary["episodes"]}
    assert res.header.episode_id in episodes and len(episodes) >= 2
    # The recording replays offline: every role answers from the log (the replay backend),
    # and the episode runs again to the same program.
    (log,) = sorted((tmp_path / "run").glob("*.mcap"))
    again = subprocess.run(
        _cli("demo", "--backend", f"replay:{log}", "--instruction", "Close the gripper.",
             "--out", str(tmp_path / "replay")),
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert again.returncode == 0, again.stdout[-2000:] + again.stderr[-2000:]
    (replayed,) = _inspect(tmp_path / "replay", "")["episodes"]
    assert replayed["outcome"] == "executed"
    assert "replay:" in again.stdout and "gripper_ctrl('close')" in again.stdout


def test_a_15_s_partition_of_the_roles_host_loses_no_episode(hosts: Hosts, tmp_path: Path) -> None:
    """Episodes are submitted one after another while the roles host (supervisor, LLM roles,
    library) is cut off the router for 15 s, longer than the 10 s lease. Every submission
    ends with a result (an episode in flight is sent again once when its supervisor is
    lost), none twice; the recording is complete or each gap is one its sender explained in
    a `reconnected` event, which `inspect` lists."""
    results: list[EpisodeResult] = []
    failures: list[str] = []
    with _running(hosts, tmp_path) as operator:
        first = operator("submit", "Close the gripper.", "--json", "--timeout", "120")
        assert first.returncode == 0, first.stderr

        def submit_all() -> None:
            for i in range(6):
                out = operator("submit", f"Move the gripper {i + 1} cm up.", "--json",
                               "--timeout", "120", timeout=400)  # fmt: skip
                try:
                    results.append(
                        msgspec.json.decode(out.stdout.strip().splitlines()[-1], type=EpisodeResult)
                    )
                except (IndexError, msgspec.DecodeError):
                    failures.append(f"exit {out.returncode}: {out.stderr[-800:]}")

        worker = threading.Thread(target=submit_all)
        worker.start()
        router_end, _ = hosts.link(hosts.roles)
        ip("-n", hosts.router, "link", "set", router_end, "down")
        time.sleep(15)
        ip("-n", hosts.router, "link", "set", router_end, "up")
        worker.join(600)
        assert not worker.is_alive()
    assert not failures, failures
    assert len(results) == 6
    summary = _inspect(tmp_path)
    # None twice: each episode's result was published once (a retried submission answered
    # from the reply cache re-sends the same message; a second run would be another one).
    logs = sorted((tmp_path / "run").glob("*.mcap"))
    replies: dict[str, set[str]] = {}
    for _, _, msg in read_messages(logs[0]):
        if isinstance(msg, EpisodeResult):
            replies.setdefault(msg.header.episode_id, set()).add(msg.header.msg_id)
    for r in results:
        assert replies.get(r.header.episode_id) == {r.header.msg_id}, replies
    gaps = summary["gaps"]
    print(f"outcomes: {[r.outcome for r in results]}; gaps: {gaps.get('missing_total')} "
          f"missing, {gaps.get('explained_total')} explained; faults:", *summary["faults"],
          sep="\n  ")  # fmt: skip
    assert gaps.get("missing_total") == "0", gaps  # complete, or every gap explained
    faults = summary["faults"]
    assert any(" reconnected: " in line for line in faults), faults
    assert any(" episode_retried: " in line for line in faults), faults  # one was in flight
