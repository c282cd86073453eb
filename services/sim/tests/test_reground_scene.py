"""Which scene a task file is run in: `detect_scene`, and `sim reground` without `--scene`."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest
from triplebus.services.sim import SimError, cli
from triplebus.services.sim.reground import detect_scene, reground


def _goal(**objects: list[float]) -> str:
    return json.dumps({"gripper_pos": [0.4, 0.0, 0.3], "gripper_state": "open", **objects})


@pytest.mark.parametrize(
    ("raw", "scene"),
    [
        ([{"goal_pos": _goal(red_goal=[0.5, 0.2, 0.44])}], "observable"),
        ([{"goal_pos": _goal(block1_goal=[0.5, 0.2, 0.44])}], "partial"),
        ([{"goal_pos": json.loads(_goal(block3_goal=[0.5, 0.2, 0.44]))}], "partial"),
        ([{"scene": "partial", "goal_pos": _goal(red_goal=[0.5, 0.2, 0.44])}], "partial"),
        ([{"code": "pri.grab('block2')\n"}], "partial"),
        ([{"code": 'pos, q = pri.get_obj_pose("square_block")\n'}], "observable"),
        # Mugs are in every scene and a gripper-only goal names no object: the next task tells.
        ([{"code": "pri.grab('white_mug')"}, {"code": "pri.grab('block4')"}], "partial"),
        ([{"goal_pos": _goal()}, {"goal_pos": _goal(block2_goal=[0.5, 0.2, 0.44])}], "partial"),
        # The first task that tells decides.
        ([{"code": "pri.grab('blue_block')"}, {"code": "pri.grab('block1')"}], "observable"),
        # Unknown scene fields, an empty goal and unquoted names tell nothing.
        ([{"scene": "kitchen", "goal_pos": "", "code": "block1 = 3\n"}], "observable"),
        ([], "observable"),
    ],
)
def test_detect_scene(raw: list[dict[str, object]], scene: str) -> None:
    assert detect_scene(raw) == scene


@pytest.fixture(scope="module")
def partial_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Five generated partial-scene tasks (`triplebus bench generate --scene partial`)."""
    # the workspace installs the `triplebus` command (deploy/), which generates the file
    assert importlib.util.find_spec("triplebus.cli") is not None, "install the workspace: uv sync"
    out = tmp_path_factory.mktemp("partial") / "partial.json"
    argv = ["bench", "generate", "--scene", "partial", "--n", "5", "--seed", "1", "--out"]
    subprocess.run(
        [sys.executable, "-m", "triplebus.cli", *argv, str(out), "--workers", "1"],
        check=True,
        capture_output=True,
        timeout=120,
    )
    return out


def test_reground_detects_the_partial_scene(
    partial_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    raw = json.loads(partial_file.read_text())
    assert len(raw) == 5 and "block1_goal" in json.loads(raw[0]["goal_pos"])
    goals = tmp_path / "goals.json"
    code = cli.main(
        ["reground", str(partial_file), "--workers", "1", "--json", "--out", str(goals)]
    )
    figures = json.loads(capsys.readouterr().out)
    assert figures["scene"] == "partial" and figures["scene_detected"]
    assert code == 0 and figures["executed"] == figures["tasks"] == 5 and not figures["failures"]
    # The generator grounded its goals in this simulator: re-grounding reaches them again.
    assert figures["fidelity"]["n"] == 5 and figures["fidelity"]["match_rate"] == 1.0
    assert "block1_goal" in json.loads(json.loads(goals.read_text())[0]["goal_pos"])


def test_an_explicit_scene_overrides_and_a_wrong_one_is_refused(
    partial_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SimError, match=r"task 0's goal scores block1.*detected.*'partial'"):
        reground(partial_file, scene="observable", workers=1)
    assert cli.main(["reground", str(partial_file), "--scene", "observable", "--json"]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and "observable" in captured.err and "block1" in captured.err
