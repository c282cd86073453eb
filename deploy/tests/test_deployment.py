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
from triplebus.cli._deployment import Deployment, DeploymentConfig, ProcSpec, free_hub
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


@pytest.mark.skipif(
    not sys.platform.startswith("linux"), reason="parent-death signal is Linux-only"
)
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
