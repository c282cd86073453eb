"""`triplebus bench simplifier` on a real `bench ldip` run (rules backend, real processes):
the recorded plans scored beside the episodes' outcomes, then the same requests asked again of
a real HTTP chat server per prompt version."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from scripted_chat_server import ChatServer, Reply, completion
from triplebus.bench.runner import read_rows
from triplebus.bench.simplify import run_bench, score_recorded
from triplebus.cli import main as triplebus
from triplebus.schemas import ModelConfig


@pytest.mark.slow
@pytest.mark.timeout(420)
def test_plans_are_scored_recorded_and_asked_again(
    ldip_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "run"
    argv = ["bench", "ldip", str(ldip_file), "--limit", "5", "--workers", "1",
            "--embedder", "hash", "--out", str(run), "--no-progress", "--json"]  # fmt: skip
    assert triplebus(argv) == 0
    capsys.readouterr()
    rows = {r.index: r for r in read_rows(run / "results.jsonl")}

    # The rules planner's plans: the scorer and the episodes agree on every one of them.
    fig = score_recorded(run)
    assert fig["tasks"] == 5 and fig["source"] == "recorded" and fig["skipped"] == []
    assert {e["index"]: e["verdict"] == "right" for e in fig["plans"]} == {
        i: r.success for i, r in rows.items()
    }
    assert fig["right"] == fig["successes"] == 5  # the fixture's first tasks are the planner's
    assert fig["wrong_and_succeeded"] == fig["right_and_failed"] == []

    # Asked again, in the run's order: the first answer is that task's recorded (right) plan,
    # the second names an object the scene does not have, the third is no JSON; the last two
    # get the server's default reply (no JSON either).
    order = [e["index"] for e in fig["plans"]]
    server = ChatServer()
    try:
        first = json.dumps({"tasks": rows[order[0]].tasks, "unresolved": [], "cannot": ""})
        server.script.extend(
            [
                Reply(body=completion(first)),
                Reply(body=completion('{"tasks": ["Pick up no_such_block."], "unresolved": []}')),
                Reply(body=completion("I would stack them.")),
            ]
        )
        cfg = ModelConfig(backend="openai", model="m", base_url=server.url, json_schema=True,
                          json_format="json_object", retries=0)  # fmt: skip
        (v4,) = run_bench(run, cfg, ["v4"], progress=False)["variants"]
        verdicts = [e["verdict"] for e in v4["plans"]]
        assert [e["index"] for e in v4["plans"]] == order
        assert verdicts == ["right", "wrong objects", "no answer", "no answer", "no answer"]
        assert "LLMMalformedResponse" in v4["plans"][2]["error"]
        assert [e["answer"] for e in v4["plans"][:3]] == [
            first,
            '{"tasks": ["Pick up no_such_block."], "unresolved": []}',
            "I would stack them.",
        ]  # what the model wrote, kept whole
        assert v4["calls"] == 5 and v4["right"] == 1 and v4["by_level"]
        # v4 asks for grammar-constrained JSON: every task a pattern over the scene's names
        fmt = server.seen[0].body["response_format"]
        assert fmt["type"] == "json_object"
        pattern = fmt["schema"]["properties"]["tasks"]["items"]["pattern"]
        assert "Place " in pattern and "black_mug" in pattern and "no_such_block" not in pattern
    finally:
        server.close()

    # The command: the recorded plans as a table; a directory that is no run is a clear error.
    png = tmp_path / "plans.png"
    assert triplebus(["bench", "simplifier", str(run), "--plot", str(png)]) == 0
    table = capsys.readouterr().out
    assert "plans right" in table and "right plan but failed: —" in table
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert triplebus(["bench", "simplifier", str(tmp_path)]) == 2
    assert "is not a `bench ldip` run" in capsys.readouterr().err
    # a version the simplifier does not have is refused before any model call
    argv = ["bench", "simplifier", str(run), "--versions", "v4,v9",
            "--backend", "openai:m@http://127.0.0.1:9/v1"]  # fmt: skip
    assert triplebus(argv) == 2
    assert "simplifier prompt 'v9'" in capsys.readouterr().err
    # a method the run did not run
    assert triplebus(["bench", "simplifier", str(run), "--method", "cfr"]) == 2
    assert "no episodes of method 'cfr'" in capsys.readouterr().err
