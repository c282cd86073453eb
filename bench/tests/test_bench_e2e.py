"""One small benchmark through real processes: the first tasks of the shipped LDIP-format
file, rules backend, one sim worker; outputs (JSONL, JSON, MCAP, report) and resuming after a
simulated crash."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest
from triplebus.bench.cli import register_bench
from triplebus.bench.runner import read_rows


def _cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    register_bench(parser.add_subparsers())
    args = parser.parse_args(argv)
    return int(args.func(args))


@pytest.mark.slow
@pytest.mark.timeout(420)
def test_small_run_outputs_and_resume(
    ldip_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    assert (
        _cli(
            [
                "ldip",
                str(ldip_file),
                "--limit",
                "3",
                "--workers",
                "1",
                "--backend",
                "rules",
                "--out",
                str(out),
                "--json",
                "--no-progress",
            ]
        )
        == 0
    )
    figures = json.loads(capsys.readouterr().out)
    assert figures["tasks"] == 3 and figures["episodes"] == 3
    overall = figures["methods"]["triple-s"]["overall"]
    # The file's first three tasks are within what the rules planner handles: all succeed.
    assert overall["tasks"] == 3 and overall["sr"] == 1.0
    assert "overall_published" in figures["methods"]["triple-s"]

    rows = read_rows(out / "results.jsonl")
    assert sorted(r.index for r in rows) == [0, 1, 2]
    assert all(r.err is not None and r.err_published is not None for r in rows)
    assert all(r.executed and r.success for r in rows), [(r.index, r.outcome) for r in rows]
    assert json.loads((out / "results.json").read_text(encoding="utf-8"))["episodes"] == 3
    mcaps = list((out / "triple-s" / "run0").glob("*.mcap"))
    assert len(mcaps) == 1 and mcaps[0].stat().st_size > 1000
    assert (out / "report.md").read_text(encoding="utf-8").startswith("# LDIP benchmark")
    assert (out / "by_level.png").read_bytes()[:4] == b"\x89PNG"
    assert list(out.glob("regrounded-*.json"))

    # A crash after two episodes: the last line is lost (and a half-written one remains).
    lines = (out / "results.jsonl").read_bytes().splitlines(keepends=True)
    kept = lines[:2]
    (out / "results.jsonl").write_bytes(b"".join(kept) + lines[2][:20])
    assert _cli(["ldip", "--resume", str(out), "--json", "--no-progress"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["episodes"] == 3
    rows = read_rows(out / "results.jsonl")
    assert sorted(r.index for r in rows) == [0, 1, 2]  # only the lost task ran again
    assert (out / "results.jsonl").read_bytes().startswith(b"".join(kept))

    # Nothing left to do: no deployment starts, the figures are rebuilt from the JSONL.
    before = sorted(p.name for p in (out / "triple-s" / "run0").glob("*.mcap"))
    assert _cli(["ldip", "--resume", str(out), "--json", "--no-progress"]) == 0
    assert json.loads(capsys.readouterr().out)["episodes"] == 3
    assert sorted(p.name for p in (out / "triple-s" / "run0").glob("*.mcap")) == before
    assert len(read_rows(out / "results.jsonl")) == 3
