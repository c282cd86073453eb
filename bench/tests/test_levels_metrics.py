"""Complexity levels and SR / Err / ESR aggregation."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from triplebus.bench.levels import LEVELS, api_call_count, complexity, implicit_terms
from triplebus.bench.metrics import Row, by_group, summarize, summary_table


def test_explicit_short_task_is_level_one() -> None:
    c = complexity("Close the gripper.", "pri.gripper_ctrl('close')\n")
    assert (c.level, c.implicit, c.api_calls) == (1, 0, 1)


@pytest.mark.parametrize(
    ("text", "n"),
    [
        ("Put the red block on the blue block.", 0),
        ("Put the banana colored block on the blue block.", 1),
        ("Lift the block that shares the color with a ripe tomato.", 1),
        ("Stack the block with no corners on the night-colored mug.", 2),
        ("I am facing you, please move your gripper 20cm to my left.", 1),
        ("Pick up the lightest block.", 1),
        ("Move above the cup you drink coffee from.", 1),
        ("Pick up the block farthest from the sky colored block.", 2),
        ("Put the sky, strawberry, butter, and grass colored cube into the red mug.", 4),
        ("Put the red, blue and green colored cubes into the white mug.", 0),
    ],
)
def test_implicit_terms(text: str, n: int) -> None:
    assert implicit_terms(text) == n


def test_api_calls_and_level_grow_with_length_and_implication() -> None:
    stack = (
        "pri.grab('red_block')\np, q = pri.get_obj_pose('blue_block')\n"
        "pri.move(p, q)\npri.gripper_ctrl('open')\npri.reset_robot()\n"
    )
    assert api_call_count(stack) == 5
    explicit = complexity("Put the red block on the blue block.", stack)
    implicit = complexity("Put the apple colored block on the sky colored block.", stack)
    assert explicit.level == 2 and implicit.level == 4
    chain = stack * 3  # 15 calls: the longest bucket
    assert (
        complexity(
            "Put the sky, strawberry, and butter colored cubes into the night colored "
            "mug in order.",
            chain,
        ).level
        == 7
    )


def test_levels_cover_the_shipped_suite(ldip_file: Path) -> None:
    # The shipped file was picked to hold every level (LDIP1_v1's: `triplebus bench calibrate`).
    tasks = json.loads(ldip_file.read_text(encoding="utf-8"))
    levels = {complexity(t["instruction"], t["code"]).level for t in tasks}
    assert levels == set(LEVELS)


def _row(
    run: int,
    *,
    ok: bool = True,
    err: float = 0.01,
    fam: str = "pick_up",
    level: int = 1,
    method: str = "m",
    epoch: int = 0,
    idx: int = 0,
) -> Row:
    return Row(
        method=method,
        run=run,
        epoch=epoch,
        index=idx,
        instruction="x",
        family=fam,
        level=level,
        outcome="success" if err < 0.05 else "failure",
        executed=ok,
        err=err,
        success=ok and err < 0.05,
        err_published=err + 0.01,
        success_published=ok and err + 0.01 < 0.05,
    )


def test_summarize_sr_err_esr() -> None:
    rows = [_row(0, err=0.0), _row(0, err=0.2), _row(0, ok=False, err=0.3), _row(0, err=0.04)]
    s = summarize(rows)
    assert s.tasks == 4 and s.runs == 1
    assert s.sr == pytest.approx(0.5)
    assert s.err == pytest.approx(0.135)
    assert s.esr == pytest.approx(2 / 3)
    pub = summarize(rows, published=True)
    assert pub.sr == pytest.approx(0.25)  # 0.04 + 0.01 is no longer below the threshold


def test_mean_and_std_over_runs() -> None:
    rows = [_row(0, err=0.0), _row(0, err=0.0, idx=1), _row(1, err=0.0), _row(1, err=0.5, idx=1)]
    s = summarize(rows)
    assert s.runs == 2
    assert s.sr == pytest.approx(0.75) and s.sr_std == pytest.approx(0.25)


def test_groups_and_summary_table() -> None:
    rows = [
        _row(0, fam="pick_up", level=1),
        _row(0, fam="combined", level=7, err=0.5, idx=1),
        _row(0, method="n", idx=0),
        _row(0, epoch=1, idx=0),
        _row(0, epoch=1, idx=1, err=0.0),
    ]
    fams = by_group([r for r in rows if r.method == "m" and r.epoch == 0], lambda r: r.family)
    assert fams["combined"].sr == 0.0 and fams["pick_up"].sr == 1.0
    table = summary_table(rows)
    assert set(table["methods"]) == {"m", "n"}
    m = table["methods"]["m"]
    assert m["by_epoch"]["0"]["sr"] == 0.5 and m["by_epoch"]["1"]["sr"] == 1.0
    assert m["overall"]["sr"] == 1.0  # overall = the last epoch
    assert set(m["by_level"]) == {"1"}
