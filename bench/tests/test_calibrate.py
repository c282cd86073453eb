"""`triplebus bench calibrate` on the shipped generated file (the published LDIP1_v1 file is
checked with the same command by hand, docs/DEVELOPING.md)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest
from triplebus.bench.calibrate import calibrate
from triplebus.bench.cli import register_bench


def _cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    register_bench(parser.add_subparsers())
    args = parser.parse_args(argv)
    return int(args.func(args))


@pytest.mark.slow
def test_calibrate_a_generated_file(ldip_file: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert _cli(["calibrate", str(ldip_file), "--workers", "2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["kind"] == "generated" and out["tasks"] == 20 and out["ok"]
    assert [c["name"] for c in out["checks"]] == [
        "reference programs execute",
        "goals are the simulator's own",
        "classifier agrees with the generator",
    ]
    assert out["fidelity"]["match_rate"] == 1.0
    assert out["levels"] == [1, 2, 3, 4, 5, 6, 7]


@pytest.mark.slow
def test_calibrate_fails_on_a_goal_the_code_does_not_reach(ldip_file: Path, tmp_path: Path) -> None:
    tasks = json.loads(ldip_file.read_text(encoding="utf-8"))[:3]
    goal = json.loads(tasks[1]["goal_pos"])
    goal["gripper_pos"][0] += 0.2
    tasks[1]["goal_pos"] = json.dumps(goal)
    tasks[2]["code"] = "```python\npri.no_such_call()\n```"
    moved = tmp_path / "moved.json"
    moved.write_text(json.dumps(tasks), encoding="utf-8")
    out = calibrate(moved, workers=1)
    assert out["kind"] == "generated" and not out["ok"]
    failed = {c["name"]: c["detail"] for c in out["checks"] if not c["ok"]}
    assert failed == {
        "reference programs execute": "2/3",
        "goals are the simulator's own": "50.0% of 2 (mean L1 0.1)",
    }


def test_default_file_is_the_published_one_in_place() -> None:
    parser = argparse.ArgumentParser()
    register_bench(parser.add_subparsers())
    args = parser.parse_args(["calibrate"])
    assert Path(args.file) == Path("../shared/ldip/LDIP1_v1.json")


def test_a_missing_file_is_a_usage_error(tmp_path: Path) -> None:
    assert _cli(["calibrate", str(tmp_path / "absent.json")]) == 2
