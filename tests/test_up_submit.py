"""`triplebus up CONFIG.toml` as a long-lived deployment, `triplebus submit` against it, and a
clean stop on SIGINT with no stray processes."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from busproc import Proc, free_port

pytestmark = pytest.mark.slow


def test_up_then_submit_then_stop(tmp_path: Path) -> None:
    hub = f"tcp/127.0.0.1:{free_port()}"
    roles = ("sim", "library", "simplifier", "solver", "summarizer", "supervisor")
    toml = ['ns = "uptest"', f'hub = "{hub}"', f'run_dir = "{tmp_path / "up"}"']
    toml += [f'[[processes]]\nrole = "{r}"' for r in roles]
    cfg = tmp_path / "up.toml"
    cfg.write_text("\n".join(toml) + "\n")
    up = Proc([sys.executable, "-m", "triplebus.cli", "up", str(cfg)])
    try:
        up.expect("triplebus up:", 180)
        sub = subprocess.run(
            [sys.executable, "-m", "triplebus.cli", "submit", "Open the gripper.", "--json",
             "--ns", "uptest", "--connect", hub],
            capture_output=True, text=True, timeout=180,
        )  # fmt: skip
        assert sub.returncode == 0, sub.stderr[-2000:]
        res = json.loads(sub.stdout)
        assert res["type"] == "EpisodeResult" and res["outcome"] == "executed"
        assert res["tasks"] == ["open the gripper"] and "gripper_ctrl('open')" in res["code"]
        up.popen.send_signal(signal.SIGINT)
        assert up.popen.wait(60) == 0
    finally:
        up.stop()
    pids = [int(p) for p in subprocess.run(["pgrep", "-f", "node.ns=uptest"], capture_output=True,
                                           text=True).stdout.split()]  # fmt: skip
    assert pids == [], f"stray processes after triplebus up stopped: {pids}"
