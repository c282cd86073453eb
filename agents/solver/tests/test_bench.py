"""`triplebus bench solver` against a real HTTP chat server: it counts what came back."""

from __future__ import annotations

import json
from pathlib import Path

import msgspec
import pytest
from mcap.writer import Writer
from role_requests import requests
from scripted_chat_server import ChatServer, Reply, completion
from triplebus.agents.solver._bench import read_solve_requests, run_bench
from triplebus.cli import main as triplebus
from triplebus.schemas import ModelConfig, SolveRequest


def _log(path: Path, reqs: list[SolveRequest]) -> None:
    with path.open("wb") as f:
        w = Writer(f)
        w.start()
        schema = w.register_schema("triplebus.SolveRequest", "jsonschema", b"{}")
        channel = w.register_channel("triplebus/t/rpc/solver/s-1/req", "json", schema)
        for i, r in enumerate(reqs):
            w.add_message(channel, log_time=i, publish_time=i, data=msgspec.json.encode(r))
        w.finish()


def test_answers_are_counted_by_form_repair_refusal_and_cut_off(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    base = requests()["solver"]
    assert isinstance(base, SolveRequest)
    first = msgspec.structs.replace(base, attempt=1, feedback="", previous_code="")
    reqs = [
        msgspec.structs.replace(first, header=msgspec.structs.replace(first.header, msg_id=f"m{i}"))
        for i in range(3)
    ]
    retry = msgspec.structs.replace(reqs[0], attempt=2, feedback="boom")  # not a first attempt
    _log(tmp_path / "run.mcap", [*reqs, reqs[0], retry])
    assert [r.header.msg_id for r in read_solve_requests(tmp_path / "run.mcap")] == [
        "m0",
        "m1",
        "m2",
    ]

    server = ChatServer()
    try:
        answers = [
            Reply(body=completion("```python\npri.grab('block1')\n```")),
            Reply(body=completion("```python\na()\n```\n```python\npri.reset_robot()\n```")),
            Reply(body=completion("I would pick it up.")),
            # the `stop` variant: a cut-off answer, then its retry with twice the budget
            Reply(body=completion("```python\npri.gr", finish="length")),
            Reply(body=completion("```python\npri.grab('block1')\n")),
            Reply(body=completion("```python\nimport os\n```")),
            Reply(body=completion("pri.grab('block1')")),
        ]
        server.script.extend(answers)
        cfg = ModelConfig(backend="openai", model="m", base_url=server.url, max_tokens=64)
        fig = run_bench(tmp_path / "run.mcap", cfg, stop=["END"], progress=False)
        plain, stop = fig["variants"]
        assert plain["forms"] == {"block": 1, "blocks": 1} and plain["parsed"] == 2
        assert list(plain["refused"].values()) == [1] and plain["cut_off"] == 0
        assert stop["forms"] == {"unclosed": 1, "block": 1, "bare": 1}
        assert stop["cut_off"] == 1 and stop["calls"] == 4 and stop["static_check_refused"] == 1
        bodies = [s.body for s in server.seen]
        assert [b.get("stop") for b in bodies] == [None] * 3 + [["END"]] * 4
        assert [b["max_tokens"] for b in bodies[3:5]] == [64, 128]

        server.script.extend(answers[:3])
        rc = triplebus(["bench", "solver", str(tmp_path / "run.mcap"), "--json", "--limit", "3",
                        "--backend", f"openai:m@{server.url}", "--context", "100000"])  # fmt: skip
        out = json.loads(capsys.readouterr().out)
        assert rc == 0 and [v["variant"] for v in out["variants"]] == ["unfitted", "fitted"]
        assert out["variants"][0]["parsed"] == 2  # the three scripted answers, then "hello"
    finally:
        server.close()


def test_a_missing_or_broken_log_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    for log in (tmp_path / "missing.mcap", tmp_path / "junk.mcap"):
        rc = triplebus(["bench", "solver", str(log), "--backend", "openai:m@http://127.0.0.1:9/v1"])
        err = capsys.readouterr().err
        assert rc == 2 and err.startswith("triplebus bench solver: cannot read solve requests")
