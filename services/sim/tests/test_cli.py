"""The CLI: `sim exec` (one or several programs on one sandbox), `sim reground` (on a small
task file), parser registration."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import pytest
from triplebus.policy.scoring import parse_goal, state_error
from triplebus.services.sim import cli


def test_register_adds_sim_and_bench_sim() -> None:
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")
    cli.register(sub)
    bench = sub.add_parser("bench").add_subparsers(dest="bench")
    cli.register_bench(bench)
    args = parser.parse_args(["sim", "exec", "x.py", "--scene", "partial", "--json"])
    assert args.func is cli._cmd_exec and args.scene == "partial" and args.json
    assert parser.parse_args(["sim", "exec", "a.py", "b.py"]).files == [Path("a.py"), Path("b.py")]
    args = parser.parse_args(["sim", "reground", "t.json", "--workers", "1"])
    assert args.func is cli._cmd_reground and args.workers == 1 and args.scene is None
    assert parser.parse_args(["bench", "sim", "--limit", "3"]).func is cli._cmd_bench


def _exec(capsys: pytest.CaptureFixture[str], *argv: str | Path) -> tuple[int, dict[str, Any]]:
    code = cli.main(["exec", *map(str, argv), "--json"])
    return code, json.loads(capsys.readouterr().out)


def test_exec_json_and_render(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    policy = tmp_path / "p.py"
    policy.write_text("```python\npri.grab('red_block')\npri.say('hi')\n```\n")
    png = tmp_path / "out.png"
    code, out = _exec(capsys, policy, "--render", png)
    assert code == 0 and out["ok"] and out["scene"] == "observable"
    (run,) = out["programs"]
    assert run["said"] == ["hi"] and run["final_state"]["gripper_state"] == "close"
    assert run["api_calls"] == 2 and run["calls"] == ["grab('red_block')", "say('hi')"]
    assert run["render"] == str(png) and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    policy.write_text("x = 1\npri.grab('nothing')\n")
    code, out = _exec(capsys, policy)
    (bad,) = out["programs"]
    assert code == 1 and not out["ok"]
    assert bad["error_kind"] == "unknown_object" and bad["error_line"] == 2


def test_exec_reports_each_program_run_on_one_sandbox(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    good, bad = tmp_path / "good.py", tmp_path / "bad.py"
    good.write_text("pri.grab('red_block')\npri.say('hi')\n")
    bad.write_text("x = 1\npri.grab('nothing')\n")
    png = tmp_path / "view.png"
    code, out = _exec(capsys, good, bad, good, "--render", png)
    assert code == 1 and not out["ok"]
    runs = out["programs"]
    assert out["isolation"].startswith("namespaces (pid, mount, net, ipc, uts")
    assert [r["file"] for r in runs] == [str(good), str(bad), str(good)]
    assert [r["ok"] for r in runs] == [True, False, True]
    assert runs[1]["error_kind"] == "unknown_object" and runs[1]["error_line"] == 2
    assert "'nothing'" in runs[1]["error_message"]
    assert [r["api_calls"] for r in runs] == [2, 0, 2]
    assert all(r["wall_time_s"] > 0 for r in runs)
    assert len({r["worker_pid"] for r in runs}) == 1 and runs[0]["worker_pid"] is not None
    # The same program from a reset scene ends in the same state, whatever ran before.
    assert runs[0]["final_digest"] and runs[0]["final_digest"] == runs[2]["final_digest"]
    assert runs[0]["final_state"] == runs[2]["final_state"]
    assert [r["render"] for r in runs] == [str(tmp_path / "view-1.png"), "",
                                           str(tmp_path / "view-3.png")]  # fmt: skip
    assert (tmp_path / "view-3.png").is_file() and not (tmp_path / "view-2.png").exists()
    # The table names each program, its result and its final-state digest.
    assert cli.main(["exec", str(good), str(bad)]) == 1
    table = capsys.readouterr().out
    assert "unknown_object" in table and runs[0]["final_digest"] in table


def test_exec_detects_the_scene_from_the_object_names(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    policy = tmp_path / "p.py"
    policy.write_text("pri.grab('block2')\n")
    code, out = _exec(capsys, policy)
    assert code == 0 and out["scene"] == "partial"
    assert "block2" in out["programs"][0]["final_state"]["objects"]
    code, out = _exec(capsys, policy, "--scene", "observable")
    assert code == 1 and out["programs"][0]["error_kind"] == "unknown_object"


# A probe whose report depends on the scene it starts from and on `np.pi`, `math.pi`, `abs`.
_PROBE = """\
pos, quat = pri.get_obj_pose('green_block')
pri.move(pos + np.array([0.0, 0.05 * math.cos(np.pi), 0.25 + 0.05 * math.sin(math.pi / 2)]), quat)
pri.say(repr(float(np.pi)) + ' ' + repr(math.pi) + ' ' + str(abs(-2)))
"""
# ... and on the state of `np.random` (which a worker seeds alike for each of its runs).
_RNG_PROBE = _PROBE + "print(repr(float(np.random.rand())))\n"


def _same_report(p: dict[str, Any], ref: dict[str, Any]) -> None:
    assert p["ok"] and p["final_digest"] == ref["final_digest"]
    assert p["final_state"] == ref["final_state"]
    assert (p["said"], p["printed"], p["calls"]) == (ref["said"], ref["printed"], ref["calls"])


def test_exec_world_changes_do_not_carry_over(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    probe, mover = tmp_path / "probe.py", tmp_path / "mover.py"
    probe.write_text(_PROBE)
    # Accepted by the static check; leaves the red block and the arm somewhere else.
    mover.write_text("pri.pick_and_place_next_to('red_block', 'green_block', 'left', 0.1)\n")
    code, alone = _exec(capsys, probe)
    assert code == 0
    code, after = _exec(capsys, mover, probe, probe)
    assert code == 0
    ref = alone["programs"][0]
    moved, *probes = after["programs"]
    # The mover did change the world: the red block is somewhere else at its end.
    red = ref["final_state"]["objects"]["red_block"]["position"]
    assert math.dist(moved["final_state"]["objects"]["red_block"]["position"], red) > 0.05
    # ... and the probe after it, and run twice on that sandbox, reports as on a fresh one.
    for p in probes:
        _same_report(p, ref)


def test_exec_interpreter_changes_do_not_carry_over(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    probe = tmp_path / "probe.py"
    probe.write_text(_RNG_PROBE)
    mutators = {
        "attributes.py": "np.pi = 4.0\nmath.pi = 4.0\n",
        "names.py": "abs = len\nprint = None\nnp = None\nmath = None\n",
        "rng.py": "np.random.seed(5)\nx = np.random.rand(100)\n",
    }
    files = [probe]
    for name, code in mutators.items():
        (tmp_path / name).write_text(code)
        files += [tmp_path / name, probe]
    _, out = _exec(capsys, *files)
    ref, *runs = out["programs"]
    assert ref["said"] == [f"{math.pi!r} {math.pi!r} 2"]
    # A mutator is refused by the static check or runs without reaching the next program.
    assert any(m["ok"] for m in runs[::2]), "every mutator was refused: nothing ran to carry over"
    for m, p in zip(runs[::2], runs[1::2], strict=True):
        assert m["ok"] or m["error_kind"] == "rejected", m
        _same_report(p, ref)


@pytest.mark.slow
def test_reground_a_task_file(
    ldip_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    tasks = json.loads(ldip_file.read_text())
    picked = tasks[:10]
    small = tmp_path / "small.json"
    small.write_text(json.dumps(picked))
    goals = tmp_path / "goals.json"
    code = cli.main(["reground", str(small), "--out", str(goals), "--workers", "2", "--json",
                     "--chain", "4"])  # fmt: skip
    figures = json.loads(capsys.readouterr().out)
    assert code == 0 and figures["executed"] == 10 and figures["failures"] == []
    # The file was generated in this simulator: its goals are the states the codes reach.
    fidelity = figures["fidelity"]
    assert fidelity["n"] == 10 and fidelity["match_rate"] == 1.0 and fidelity["mean_l1"] < 1e-9
    assert [c["index"] for c in figures["chained"]] == [4]
    assert figures["chained"][0]["reset_l1"] < 1e-9
    assert figures["chained"][0]["chained_l1"] is not None
    written = json.loads(goals.read_text())
    assert len(written) == 10
    for w, t in zip(written, picked, strict=True):
        error = state_error(parse_goal(w["goal_pos"]), parse_goal(t["goal_pos"]))
        assert error < 1e-9, t["instruction"]
