"""The task generator: families, implicit kinds, reference code run in the real sim,
grounded goals, and a held-out vocabulary disjoint from the train one."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import pytest
from triplebus.bench.cli import register_bench
from triplebus.bench.generate import FAMILIES, HELD_OUT, TRAIN, generate_suite, vocabulary_words
from triplebus.bench.suite import detect_scene
from triplebus.policy.scoring import parse_goal, state_error
from triplebus.services.sim import Sandbox
from triplebus.services.sim.reground import strip_fence


@pytest.fixture(scope="module")
def observable() -> list[dict[str, Any]]:
    return generate_suite(n=40, seed=3, scene="observable", vocab="train", workers=2)


@pytest.fixture(scope="module")
def partial() -> list[dict[str, Any]]:
    return generate_suite(n=30, seed=4, scene="partial", vocab="held-out", workers=2)


def test_every_family_and_ldip_format(
    observable: list[dict[str, Any]], partial: list[dict[str, Any]]
) -> None:
    for suite, scene in ((observable, "observable"), (partial, "partial")):
        assert {t["family"] for t in suite} == set(FAMILIES)
        for t in suite:
            assert isinstance(t["instruction"], str) and t["instruction"]
            assert t["code"].startswith("```python\n") and t["code"].endswith("```")
            goal = json.loads(t["goal_pos"])  # a JSON string, as in LDIP
            assert goal["gripper_state"] in ("open", "close", "initial")
            keys = (
                {"red_goal", "green_goal", "blue_goal", "yellow_goal"}
                if scene == "observable"
                else {"block1_goal", "block2_goal", "block3_goal", "block4_goal"}
            )
            assert keys <= set(goal)
        assert detect_scene(suite) == scene


def test_every_kind_of_implicit_reference(
    observable: list[dict[str, Any]], partial: list[dict[str, Any]]
) -> None:
    kinds = {k for t in observable for k in t["implicit"]}
    assert {"colour", "mug", "shape", "relative", "perspective"} <= kinds
    assert "weight" in {k for t in partial for k in t["implicit"]}
    implicit = sum(1 for t in observable if t["implicit"])
    assert 0.25 * len(observable) <= implicit <= 0.9 * len(observable)


def test_goals_are_what_the_sim_reaches(
    observable: list[dict[str, Any]], partial: list[dict[str, Any]]
) -> None:
    with Sandbox() as box:
        for suite, scene in ((observable, "observable"), (partial, "partial")):
            for t in suite[:4] + [t for t in suite if t["implicit"]][:2]:
                out = box.execute(strip_fence(t["code"]), scene=scene)
                assert out.ok, (t["instruction"], out.error_message)
                assert out.final_state is not None
                goal = parse_goal(t["goal_pos"])
                assert state_error(out.final_state, goal) < 1e-3, t["instruction"]


def test_conventions_of_placement_codes(observable: list[dict[str, Any]]) -> None:
    for t in observable:
        code = strip_fence(t["code"])
        if t["family"] in ("put_in_mug", "stack_on_block", "place_next_to", "stack_on_mug"):
            assert "pri.grab(" in code and "pri.gripper_ctrl('open')" in code
            assert code.rstrip().endswith("pri.reset_robot()")
        if t["family"] == "put_in_mug":
            assert "0.15])" in code
        if t["family"] == "gripper_move":
            assert "pri.get_current_pose()" in code


def test_held_out_vocabulary_is_disjoint() -> None:
    train, held = vocabulary_words(TRAIN), vocabulary_words(HELD_OUT)
    assert not train & held
    train_syn = {w for ws in TRAIN.colour.values() for w in ws}
    held_syn = {w for ws in HELD_OUT.colour.values() for w in ws}
    assert not train_syn & held_syn
    assert {"canary", "ruby", "cobalt", "emerald"} <= held_syn


def test_held_out_suite_uses_no_train_synonym() -> None:
    suite = generate_suite(
        n=12, seed=9, scene="observable", vocab="held-out", workers=2, p_implicit=1.0
    )
    train_syn = {w for ws in TRAIN.colour.values() for w in ws}
    text = " ".join(t["instruction"].lower() for t in suite)
    assert not {w for w in train_syn if re.search(rf"\b{w}\b", text)}
    held_syn = {w for ws in HELD_OUT.colour.values() for w in ws}
    assert any(re.search(rf"\b{w}\b", text) for w in held_syn)


def test_same_seed_same_suite_and_cli(tmp_path: Path) -> None:
    import argparse

    parser = argparse.ArgumentParser()
    register_bench(parser.add_subparsers())
    out = tmp_path / "gen.json"
    args = parser.parse_args(
        [
            "generate",
            "--scene",
            "observable",
            "--n",
            "10",
            "--seed",
            "5",
            "--out",
            str(out),
            "--json",
        ]
    )
    assert args.func(args) == 0
    first = json.loads(out.read_text(encoding="utf-8"))
    again = generate_suite(n=10, seed=5, scene="observable", vocab="train", workers=1)
    assert [t["instruction"] for t in first] == [t["instruction"] for t in again]


@pytest.mark.slow
def test_the_shipped_fixture_is_what_the_generator_writes(ldip_file: Path, tmp_path: Path) -> None:
    # The command in tests/data/README.md, written elsewhere: byte for byte the shipped file.
    import argparse

    parser = argparse.ArgumentParser()
    register_bench(parser.add_subparsers())
    out = tmp_path / "ldip_fixture.json"
    args = parser.parse_args(
        ["generate", "--scene", "observable", "--vocab", "train", "--n", "20", "--seed", "6",
         "--out", str(out)]
    )  # fmt: skip
    assert args.func(args) == 0
    assert out.read_bytes() == ldip_file.read_bytes()
