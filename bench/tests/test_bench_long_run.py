"""A long run in small: a stratified subset of the shipped file, two methods, two epochs, real
processes (rules backend). SIGTERM stops it after three episodes; `--resume` finishes it; every
(method, run, epoch, task) episode is then in `results.jsonl` exactly once, and the report has
the comparison, the costs, the failures and what the library learned."""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import signal
import subprocess
from collections import Counter
from pathlib import Path

import pytest
from triplebus.bench.cli import _StopSignals, register_bench
from triplebus.bench.metrics import Row
from triplebus.bench.runner import BenchInterrupted, BenchOptions, read_rows, run_bench

METHODS = ["triple-s", "no-feedback"]


def _cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    register_bench(parser.add_subparsers())
    args = parser.parse_args(argv)
    return int(args.func(args))


def _processes_of(out: Path) -> list[int]:
    """Live processes whose command line names the run directory (the recorders do)."""
    pids = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            cmd = (proc / "cmdline").read_bytes()
        except OSError:
            continue
        if str(out).encode() in cmd and proc.name != str(os.getpid()):
            pids.append(int(proc.name))
    return pids


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_sigterm_then_resume_of_a_comparison_with_epochs(
    ldip_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    opts = BenchOptions(
        file=str(ldip_file),
        out=str(out),
        workers=1,
        backends=["rules"],
        embedder="hash",
        per_level=1,
        seed=15,
        methods=METHODS,
        epochs=1,
    )
    planned = 7 * 2 * len(METHODS)
    seen: list[Row] = []

    def on_row(row: Row) -> None:
        seen.append(row)
        if len(seen) == 3:
            os.kill(os.getpid(), signal.SIGTERM)

    with _StopSignals() as signals, pytest.raises(BenchInterrupted) as stopped:
        run_bench(opts, progress=False, on_row=on_row, should_stop=signals.is_set)
    assert signals.signum == signal.SIGTERM
    rows = read_rows(out / "results.jsonl")
    # Three episodes were saved before the signal; with one worker at most one more finished
    # while the run was stopping (an episode still in flight is dropped, not saved half-done).
    assert 3 <= len(rows) <= 4 and rows[:3] == seen[:3]
    assert {r.method for r in rows} == {"triple-s"}
    figures = stopped.value.figures
    assert figures["interrupted"] and not figures["complete"]
    assert figures["planned_episodes"] == planned and figures["episodes"] == len(rows)
    assert "**incomplete** (interrupted" in (out / "report.md").read_text(encoding="utf-8")
    last = json.loads((out / "deployments.jsonl").read_text(encoding="utf-8").splitlines()[-1])
    assert last["method"] == "triple-s" and not last["complete"]
    assert _processes_of(out) == []  # the deployment was stopped with the run
    options = json.loads((out / "options.json").read_text(encoding="utf-8"))
    assert len(options["indices"]) == 7

    # Resume from the command line; --workers is the one option it may restate differently.
    capsys.readouterr()
    argv = ["ldip", "--resume", str(out), "--workers", "1", "--no-progress", "--json"]
    assert _cli(argv) == 0
    head = json.loads(capsys.readouterr().out)
    assert head["complete"] and not head["interrupted"]
    assert head["subset"]["indices"] == options["indices"]
    rows = read_rows(out / "results.jsonl")
    keys = Counter(r.key() for r in rows)
    assert len(rows) == planned and set(keys.values()) == {1}
    assert {(m, e) for m, _, e, _ in keys} == {(m, e) for m in METHODS for e in (0, 1)}
    assert {i for _, _, _, i in keys} == set(options["indices"])
    assert len(head["sessions"]) == 2
    # Each session says which code ran it, and each row which session ran it.
    head_commit = subprocess.run(
        ["git", "-C", str(Path(__file__).parent), "rev-parse", "HEAD"],
        capture_output=True, text=True, check=True,
    ).stdout.strip()  # fmt: skip
    for session in head["sessions"]:
        code = session["code"]
        assert code["version"] == importlib.metadata.version("triplebus-bench")
        # The tests run from a checkout (CI's is a clean clone): the commit is HEAD's.
        assert code["commit"] == head_commit and isinstance(code["dirty"], bool)
    assert {r.session for r in rows} == {s["session"] for s in head["sessions"]}

    # One library entry per (method, run, epoch), the start (-1) included, across sessions.
    libs = [
        json.loads(line)
        for line in (out / "library.jsonl").read_text(encoding="utf-8").splitlines()
    ]
    assert sorted((x["method"], x["epoch"]) for x in libs) == sorted(
        (m, e) for m in METHODS for e in (-1, 0, 1)
    )
    # The first session ran triple-s only: its second MCAP file is the resumed deployment's.
    assert len(list((out / "triple-s" / "run0").glob("*.mcap"))) == 2
    assert len(list((out / "no-feedback" / "run0").glob("*.mcap"))) == 1

    # What the rows carry: stage times and model calls; the Summary stage seen on the bus.
    for r in rows:
        assert "solve" in r.stage_s and r.llm["solve"].calls >= 1, r
    ts = [r for r in rows if r.method == "triple-s"]
    assert all(r.learning is not None for r in ts if r.success)
    assert any(r.learning is not None and r.learning.proposed for r in ts)
    assert all(r.attempts == 1 for r in rows if r.method == "no-feedback")

    figures = json.loads((out / "results.json").read_text(encoding="utf-8"))
    assert set(figures["costs"]) == set(METHODS) == set(figures["failures"])
    assert figures["costs"]["triple-s"]["roles"]["solver"]["calls"] >= 14
    learned = [p for e in figures["learning"] if e["method"] == "triple-s" for p in e["proposals"]]
    assert learned and all(p["verified"] is not None for p in learned)
    assert all(p["kept"] for p in learned if p["appended"])
    report = (out / "report.md").read_text(encoding="utf-8")
    for section in (
        "## Methods compared",
        "## Cost per stage",
        "## Where episodes fail",
        "## What the library learned, per epoch",
    ):
        assert section in report
    assert "episodes 28 of 28 planned: complete; sessions 2" in report
    assert f"- code that ran the episodes: `{head_commit[:10]}`" in report
    assert (out / "stages.png").read_bytes()[:4] == b"\x89PNG"


CONFIG = Path(__file__).resolve().parents[1] / "configs" / "llm-qwen2.5-coder-1.5b.toml"


@pytest.mark.slow
@pytest.mark.timeout(420)
def test_a_model_service_that_cannot_start_stops_the_run_with_its_reason(
    ldip_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`--model-service` starts the bench's Qwen config as role llm in the deployment; with no
    model file the service exits and the run says so, with the service's own words."""
    out = tmp_path / "run"
    missing = tmp_path / "no-such-model.gguf"
    argv = [
        "ldip", str(ldip_file), "--limit", "1", "--workers", "1", "--embedder", "hash",
        "--model-service", str(CONFIG), "--backend", "service:llm-0",
        "--set", f"llm:model_file={missing}", "--out", str(out), "--no-progress",
    ]  # fmt: skip
    assert _cli(argv) == 1
    err = " ".join(capsys.readouterr().err.split())
    assert "triple-s run 0: process(es) exited during start-up: [('llm-0', 1)]" in err
    assert f"model file '{missing}': {missing} does not exist or is not a file" in err
    assert "--resume" in err
    assert _processes_of(out) == []
    assert read_rows(out / "results.jsonl") == []
    saved = json.loads((out / "options.json").read_text(encoding="utf-8"))
    assert saved["model_service"] == str(CONFIG) and saved["backends"] == ["service:llm-0"]
