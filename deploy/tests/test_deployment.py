"""A deployment's processes never outlive the process that started them."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

SCRIPT = """
import sys, time
from triplebus.runtime.deployment import Deployment, DeploymentConfig, ProcSpec, free_hub
cfg = DeploymentConfig(ns="orphan", hub=free_hub(), run_dir=sys.argv[1],
                       processes=[ProcSpec(role="simplifier"), ProcSpec(role="solver")])
dep = Deployment(cfg)
dep.start()
print(" ".join(str(p.pid) for _, p, _ in dep.procs), flush=True)
time.sleep(600)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie is dead for our purpose (its parent, init, reaps it).
    with open(f"/proc/{pid}/stat") as f:
        return f.read().split(")")[-1].split()[0] != "Z"


def test_children_die_when_the_controller_is_killed(tmp_path: Path) -> None:
    ctl = subprocess.Popen(
        [sys.executable, "-c", SCRIPT, str(tmp_path)], stdout=subprocess.PIPE, text=True
    )
    assert ctl.stdout is not None
    pids = [int(p) for p in ctl.stdout.readline().split()]
    assert len(pids) == 2 and all(_alive(p) for p in pids)
    ctl.send_signal(signal.SIGKILL)
    ctl.wait(10)
    ctl.stdout.close()
    deadline = time.monotonic() + 30
    while any(_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(_alive(p) for p in pids), "children outlived a SIGKILLed controller"


def test_ready_means_the_recorder_is_linked_to_every_process(tmp_path: Path) -> None:
    """Liveliness at the controller is not enough: peers mesh through gossip afterwards, and
    a peer without a link to the recorder is not recorded. `wait_ready` waits for the link."""
    from triplebus.runtime.deployment import Deployment, DeploymentConfig, ProcSpec, free_hub
    from triplebus.schemas import Status, topics

    roles = ("recorder", "simplifier", "solver", "summarizer")
    cfg = DeploymentConfig(
        ns="mesh",
        hub=free_hub(),
        run_dir=str(tmp_path),
        processes=[ProcSpec(role=r) for r in roles],
    )
    dep = Deployment(cfg)
    with dep.controller() as node:
        beats: list[Status] = []
        node.subscribe(topics.status_pattern("mesh", "recorder"), beats.append)
        dep.start()
        try:
            dep.wait_ready(node)
            deadline = time.monotonic() + 5  # our own subscription may deliver a bit later
            while not any(b.seen == len(roles) - 1 for b in beats):
                assert time.monotonic() < deadline, [b.seen for b in beats]
                time.sleep(0.02)
        finally:
            dep.stop()


def test_waiting_for_the_recorder_links_is_bounded_and_follows_its_heartbeat(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    import threading

    from triplebus.runtime import BusConfig, Node, NodeConfig
    from triplebus.runtime.deployment import Deployment, DeploymentConfig, ProcSpec, free_hub
    from triplebus.schemas import Status, topics

    hub = free_hub()
    cfg = DeploymentConfig(ns="links", hub=hub, run_dir=str(tmp_path), processes=[
        ProcSpec(role="recorder"), ProcSpec(role="solver", count=2)])  # fmt: skip
    dep = Deployment(cfg)
    want = dep.expected()
    bus = BusConfig(listen=[], connect=[hub])
    with (
        dep.controller() as node,
        Node(NodeConfig(role="recorder", ns="links", instance="r", bus=bus, heartbeat_s=0)) as rec,
    ):
        beat = rec.publisher(topics.status("links", "recorder", "r")).put

        def heartbeats(seen: list[int], stop: threading.Event, sent: list[int]) -> None:
            # Like a real recorder: beat every 0.3 s, repeating the last figure, so a status
            # subscription that reaches this node late still gets the current one.
            i = 0
            while not stop.is_set():
                n = seen[min(i, len(seen) - 1)]
                sent[0] = i + 1  # counted before it goes out: a reply to it finds it counted
                beat(Status(header=rec.header(), role="recorder", instance="r", seen=n))
                i += 1
                stop.wait(0.3)

        def wait_with(seen: list[int], timeout: float) -> tuple[float, int]:
            """Seconds waited, and how many beats had been sent when the wait returned."""
            stop = threading.Event()
            sent = [0]
            t0 = time.monotonic()
            beats = threading.Thread(target=heartbeats, args=(seen, stop, sent), daemon=True)
            beats.start()
            try:
                dep._wait_recorder_links(node, want, time.monotonic() + timeout)
                return time.monotonic() - t0, sent[0]
            finally:
                stop.set()
                beats.join(5)

        # "seen 2" (both solvers) is first sent at the third beat, 0.6 s in: the wait returns
        # then, not before, and not at its deadline (which would warn).
        waited, sent = wait_with([1, 1, 2], 30)
        assert sent >= 3 and waited >= 0.55, (waited, sent)
        assert "the recorder sees" not in caplog.text
        waited, _ = wait_with([1], 1.0)  # never linked: gives up at the deadline, and warns
        assert waited >= 0.9, waited
    assert "the recorder sees" in caplog.text
