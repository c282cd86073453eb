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
    toml += [
        f'[[processes]]\nrole = "{r}"' + ("\ncount = 2" if r == "solver" else "") for r in roles
    ]
    cfg = tmp_path / "up.toml"
    cfg.write_text("\n".join(toml) + "\n")
    up = Proc([sys.executable, "-m", "triplebus.cli", "up", str(cfg)])
    try:
        up.expect("triplebus up:", 180)

        def submit() -> dict[str, object]:
            sub = subprocess.run(
                [sys.executable, "-m", "triplebus.cli", "submit", "Open the gripper.", "--json",
                 "--ns", "uptest", "--connect", hub],
                capture_output=True, text=True, timeout=180,
            )  # fmt: skip
            assert sub.returncode == 0, sub.stderr[-2000:]
            return dict(json.loads(sub.stdout))

        res = submit()
        assert res["type"] == "EpisodeResult" and res["outcome"] == "executed"
        assert res["tasks"] == ["open the gripper"] and "gripper_ctrl('open')" in str(res["code"])
        # Draining one of the two solvers: it leaves, the deployment keeps serving.
        drain = subprocess.run(
            [sys.executable, "-m", "triplebus.cli", "drain", "solver", "solver-0",
             "--ns", "uptest", "--connect", hub],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert drain.returncode == 0 and "drained" in drain.stdout, drain.stderr[-2000:]
        up.expect("solver-0 left cleanly", 60)
        assert submit()["outcome"] == "executed"
        up.popen.send_signal(signal.SIGINT)
        assert up.popen.wait(60) == 0
    finally:
        up.stop()
    pids = [int(p) for p in subprocess.run(["pgrep", "-f", "node.ns=uptest"], capture_output=True,
                                           text=True).stdout.split()]  # fmt: skip
    assert pids == [], f"stray processes after triplebus up stopped: {pids}"
