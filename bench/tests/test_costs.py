"""Per-stage cost figures, what the library learned per epoch, failure breakdowns and the
summary-stage tally, on rows made by hand."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import pytest
from triplebus.bench.costs import llm_usage_of, percentile, stage_costs
from triplebus.bench.failures import failure_breakdown, learning_gaps
from triplebus.bench.learning import epoch_learning
from triplebus.bench.metrics import Learning, Row, Usage


def _row(i: int, **kw: Any) -> Row:
    base: dict[str, Any] = {
        "method": "triple-s",
        "run": 0,
        "epoch": 0,
        "index": i,
        "instruction": f"task {i}",
        "family": "pick_up",
        "level": 1,
        "outcome": "success",
        "executed": True,
        "err": 0.0,
        "success": True,
    }
    return Row(**{**base, **kw})


def test_percentile_interpolates_like_numpy() -> None:
    xs = [4.0, 1.0, 3.0, 2.0]
    assert percentile(xs, 50) == 2.5
    assert percentile(xs, 90) == pytest.approx(3.7)
    assert percentile(xs, 0) == 1.0 and percentile(xs, 100) == 4.0
    assert percentile([], 90) == 0.0


def test_stage_latency_and_model_calls_per_role() -> None:
    rows = [
        _row(
            i,
            wall_s=10.0 * (i + 1),
            stage_s={"simplify": 1.0 * (i + 1), "solve": 5.0, "total": 9.0 * (i + 1)},
            llm={
                "simplify": Usage(calls=1, latency_s=2.0, prompt_tokens=1000, completion_tokens=50),
                "solve": Usage(calls=2, latency_s=8.0, prompt_tokens=3000, completion_tokens=300),
                "verify": Usage(calls=1, latency_s=1.0, prompt_tokens=100, completion_tokens=10),
            },
            llm_s=11.0,
        )
        for i in range(4)
    ]
    rows.append(_row(9, method="cfr", wall_s=3.0, stage_s={"solve": 2.0, "total": 2.5}))
    c = stage_costs(rows)
    assert list(c) == ["cfr", "triple-s"]
    t = c["triple-s"]
    assert t["episodes"] == 4
    assert t["wall_s"]["median"] == 25.0 and t["wall_s"]["p90"] == pytest.approx(37.0)
    assert t["episode_s"]["median"] == 22.5
    assert list(t["stages"]) == ["simplify", "solve"]  # episode order, "total" apart
    assert t["stages"]["simplify"]["median"] == 2.5 and t["stages"]["solve"]["p90"] == 5.0
    solver = t["roles"]["solver"]
    assert (solver["calls"], solver["calls_per_episode"]) == (8, 2.0)
    assert (solver["prompt_tokens"], solver["completion_tokens"]) == (12000, 1200)
    assert solver["out_per_s"] == pytest.approx(1200 / 32.0)
    assert solver["in_per_s"] == pytest.approx(12000 / 32.0)
    assert solver["s_per_call"] == 4.0 and solver["prompt_tokens_per_call"] == 1500
    # The critic's calls ("verify") are the summarizer's.
    assert t["roles"]["summarizer"]["calls"] == 4
    assert t["roles"]["simplifier"]["model_s_per_episode"]["median"] == 2.0
    assert c["cfr"]["roles"] == {} and c["cfr"]["stages"]["solve"]["n"] == 1


def test_llm_usage_is_read_from_an_episode_result() -> None:
    usage = SimpleNamespace(calls=2, latency_s=3.5, prompt_tokens=700, completion_tokens=70)
    res = SimpleNamespace(llm_usage={"solve": usage})
    assert llm_usage_of(res) == {
        "solve": Usage(calls=2, latency_s=3.5, prompt_tokens=700, completion_tokens=70)
    }
    assert llm_usage_of(SimpleNamespace()) == {}  # a result of a supervisor without the field


def test_failure_breakdown_counts_stages_and_keeps_two_examples() -> None:
    rows = [
        _row(1),
        *(
            _row(10 + i, outcome="error", success=False, executed=False, attempts=1,
                 error="syntax (line 1): syntax error: '(' was never closed", code="pri.grab(\n")
            for i in range(3)
        ),
        _row(20, outcome="failure", success=False, err=0.3),
        _row(21, outcome="timeout", success=False, error="episode exceeded 180 s before solve"),
    ]  # fmt: skip
    f = failure_breakdown(rows)["triple-s"]
    assert (f["episodes"], f["failed"]) == (6, 5)
    assert list(f["stages"]) == ["timeout", "code", "goal missed"]
    code = f["stages"]["code"]
    assert code["count"] == 3 and code["details"] == {"syntax": 3}
    assert [e["index"] for e in code["examples"]] == [10, 11]
    assert code["examples"][0]["code"] == "pri.grab(\n"
    assert f["stages"]["timeout"]["details"] == {"solve": 1}


def test_what_successful_episodes_taught_the_library() -> None:
    rows = [
        _row(1, learned=["a"], learning=Learning(proposed="a", verified=True)),
        _row(2, learning=Learning(proposed="b", verified=False, reasons=["lands 0.2 away"])),
        _row(3, learning=Learning(reason="nothing new")),
        _row(4),
        _row(5, success=False, outcome="failure"),
    ]
    assert learning_gaps(rows) == {
        "triple-s": {"learned": 1, "not verified": 1, "no proposal": 1, "summary not run": 1}
    }


def test_epoch_learning_says_verified_appended_kept_and_used() -> None:
    rows = [
        _row(1, learned=["stack_it"], learning=Learning(proposed="stack_it", verified=True)),
        _row(2, learning=Learning(proposed="move_it", verified=False, reasons=["static: no"])),
        _row(3, learning=Learning(reason="only built-in calls")),
        _row(1, epoch=1, code="stack_it('red_block', 'blue_block')\n"),
        _row(2, epoch=1, code="pri.stack_it_not()\nx.stack_it()\n"),  # neither calls it
    ]
    libs = [
        {"method": "triple-s", "run": 0, "epoch": -1, "version": 1, "apis": ["move"]},
        {"method": "triple-s", "run": 0, "epoch": 0, "version": 2, "n_demos": 35, "n_apis": 9,
         "apis": ["move", "stack_it"], "new": ["stack_it"]},
    ]  # fmt: skip
    (e0, e1) = epoch_learning(rows, libs)
    assert (e0["epoch"], e0["episodes"], e0["summarized"]) == (0, 3, 3)
    assert e0["library"] == {"version": 2, "n_demos": 35, "n_apis": 9, "new": ["stack_it"]}
    stack, move = e0["proposals"]
    assert (stack["api"], stack["verified"], stack["appended"], stack["kept"]) == (
        "stack_it",
        True,
        True,
        True,
    )
    assert stack["used_later"] == 1
    assert (move["verified"], move["appended"], move["kept"], move["used_later"]) == (
        False,
        False,
        False,
        0,
    )
    assert move["reasons"] == ["static: no"]
    assert e0["no_proposal"] == [{"index": 3, "reason": "only built-in calls"}]
    assert e1["proposals"] == [] and e1["library"] == {}  # no library entry for epoch 1
