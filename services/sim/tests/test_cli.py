"""The CLI: `sim exec`, `sim reground` (on a small task file), parser registration."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest
from triplebus.services.sim import cli


def test_register_adds_sim_and_bench_sim() -> None:
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")
    cli.register(sub)
    bench = sub.add_parser("bench").add_subparsers(dest="bench")
    cli.register_bench(bench)
    args = parser.parse_args(["sim", "exec", "x.py", "--scene", "partial", "--json"])
    assert args.func is cli._cmd_exec and args.scene == "partial" and args.json
    args = parser.parse_args(["sim", "reground", "t.json", "--workers", "1"])
    assert args.func is cli._cmd_reground and args.workers == 1
    assert parser.parse_args(["bench", "sim", "--limit", "3"]).func is cli._cmd_bench


def test_exec_json_and_render(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    policy = tmp_path / "p.py"
    policy.write_text("```python\npri.grab('red_block')\npri.say('hi')\n```\n")
    png = tmp_path / "out.png"
    assert cli.main(["exec", str(policy), "--json", "--render", str(png)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] and out["said"] == ["hi"] and out["final_state"]["gripper_state"] == "close"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    policy.write_text("x = 1\npri.grab('nothing')\n")
    assert cli.main(["exec", str(policy), "--json"]) == 1
    bad = json.loads(capsys.readouterr().out)
    assert bad["error_kind"] == "unknown_object" and bad["error_line"] == 2


@pytest.mark.slow
def test_reground_a_slice_of_ldip1(
    ldip_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    tasks = json.loads(ldip_file.read_text())
    picked = [tasks[i] for i in (0, 5, 17, 40, 66, 82, 118, 126, 172, 220)]
    small = tmp_path / "small.json"
    small.write_text(json.dumps(picked))
    goals = tmp_path / "goals.json"
    code = cli.main(["reground", str(small), "--out", str(goals), "--workers", "2", "--json",
                     "--chain", "4"])  # fmt: skip
    figures = json.loads(capsys.readouterr().out)
    assert code == 0 and figures["executed"] == 10 and figures["failures"] == []
    assert figures["fidelity"]["n"] == 10
    # The published goals of these tasks are matched within the success threshold.
    assert figures["fidelity"]["match_rate"] >= 0.8
    assert figures["chained"][0]["index"] == 4
    written = json.loads(goals.read_text())
    assert len(written) == 10 and json.loads(written[0]["goal_pos"])["gripper_state"] == "close"
