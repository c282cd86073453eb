"""What a resumed run may and may not change, the `--set` and `--backend service:` options,
and the refusals a user sees — all decided before any process starts."""

from __future__ import annotations

import argparse
import json
import shutil
from dataclasses import replace
from pathlib import Path

import pytest
from triplebus.bench.cli import register_bench
from triplebus.bench.runner import (
    BenchOptions,
    ResumeMismatch,
    _backend_sets,
    _prepare,
    option_differences,
    role_sets,
)
from triplebus.bench.suite import file_digest


def _cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    register_bench(parser.add_subparsers())
    args = parser.parse_args(argv)
    return int(args.func(args))


def _started(ldip_file: Path, out: Path, **kw: object) -> BenchOptions:
    """A run directory as a run leaves it when it starts (options.json, subset.json)."""
    out.mkdir(parents=True, exist_ok=True)
    opts = BenchOptions(file=str(ldip_file), out=str(out), backends=["rules"], **kw)  # type: ignore[arg-type]
    opts, _, resumed = _prepare(opts, out)
    assert not resumed
    return opts


def test_a_new_run_saves_its_task_order_and_digest(ldip_file: Path, tmp_path: Path) -> None:
    opts = _started(ldip_file, tmp_path / "run", per_level=1, seed=15, methods=["triple-s", "cfr"])
    saved = BenchOptions.load(tmp_path / "run" / "options.json")
    assert saved.digest == file_digest(ldip_file)
    assert len(saved.indices) == 7 and saved.indices == opts.indices
    subset = json.loads((tmp_path / "run" / "subset.json").read_text(encoding="utf-8"))
    assert subset["order"] == saved.indices and sorted(subset["by_level"]) == list("1234567")
    assert subset["how"].startswith("stratified: 1 task(s) from each of levels 1, 2, 3, 4, 5")


def test_resuming_keeps_the_saved_order_and_may_change_workers_only(
    ldip_file: Path, tmp_path: Path
) -> None:
    out = tmp_path / "run"
    first = _started(ldip_file, out, per_level=1, seed=15, workers=2)
    again, _, resumed = _prepare(replace(first, workers=1, indices=[], digest=""), out)
    assert resumed and again.indices == first.indices and again.workers == 1
    assert BenchOptions.load(out / "options.json").workers == 2  # the run's own record stays
    with pytest.raises(ResumeMismatch) as exc:
        _prepare(replace(first, seed=16, epochs=2, indices=[], digest=""), out)
    assert exc.value.differences == ["--seed 15 there, 16 given", "--epochs 0 there, 2 given"]
    assert "--resume" in str(exc.value) and "another --out" in str(exc.value)


def test_the_task_file_is_compared_by_content(ldip_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    first = _started(ldip_file, out, limit=2)
    copy = tmp_path / "moved.json"
    shutil.copy(ldip_file, copy)
    assert option_differences(first, replace(first, file=str(copy))) == []
    tasks = json.loads(copy.read_text(encoding="utf-8"))
    copy.write_text(json.dumps(tasks[:5]), encoding="utf-8")
    (diff,) = option_differences(first, replace(first, file=str(copy)))
    assert diff.startswith(f"the task file ({copy}) is not the one the run started with")


def test_the_cli_refuses_a_resume_with_other_options(
    ldip_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    _started(ldip_file, out, limit=2, seed=3, embedder="hash")
    assert _cli(["ldip", "--resume", str(out), "--seed", "4", "--no-progress"]) == 2
    err = " ".join(capsys.readouterr().err.split())  # as one line, however rich wrapped it
    assert "holds a run started with other options" in err and "--seed 3 there, 4 given" in err
    # The same directory as --out of a new run with other options: refused likewise (the
    # defaults count as given: minilm is not the run's hash embedder).
    argv = ["ldip", str(ldip_file), "--out", str(out), "--limit", "2", "--seed", "3"]
    assert _cli([*argv, "--no-progress"]) == 2
    assert "--embedder hash there, minilm given" in " ".join(capsys.readouterr().err.split())
    assert not (out / "results.jsonl").exists()  # nothing ran


def test_the_cli_refuses_a_limit_on_a_stratified_subset_and_a_bad_set(
    ldip_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["ldip", str(ldip_file), "--per-level", "1", "--limit", "3", "--out", str(tmp_path)]
    assert _cli([*argv, "--no-progress"]) == 2
    assert "do not combine" in " ".join(capsys.readouterr().err.split())
    assert not (tmp_path / "options.json").exists()
    argv = ["ldip", str(ldip_file), "--set", "model.timeout_s", "--out", str(tmp_path)]
    assert _cli([*argv, "--no-progress"]) == 2
    assert "expected [ROLE:]PATH=VALUE" in " ".join(capsys.readouterr().err.split())


def test_role_overrides_and_the_model_service_backend() -> None:
    assert role_sets(["model.timeout_s=300", "supervisor:timeouts.solve=600"]) == {
        "simplifier": ["model.timeout_s=300"],
        "solver": ["model.timeout_s=300"],
        "summarizer": ["model.timeout_s=300"],
        "supervisor": ["timeouts.solve=600"],
    }
    assert role_sets(["llm:model_file=/m/q.gguf"]) == {"llm": ["model_file=/m/q.gguf"]}
    # A value may hold colons and equals signs.
    assert role_sets(["solver:model.base_url=http://h:1/v1?a=b"]) == {
        "solver": ["model.base_url=http://h:1/v1?a=b"]
    }
    with pytest.raises(ValueError, match="unknown role 'planner'"):
        role_sets(["planner:x=1"])
    with pytest.raises(ValueError, match=r"expected \[ROLE:\]PATH=VALUE"):
        role_sets(["model.timeout_s"])
    sets = _backend_sets(["service:llm-qwen", "summarizer=rules"])
    service = ["model.backend=openai", "model.service=llm-qwen", "model.json_format=json_object"]
    assert sets["solver"] == service
    assert sets["summarizer"] == [*service, "model.backend=rules", "model.model=rules-v1"]


def test_the_cli_defaults_are_the_options_defaults() -> None:
    from triplebus.bench.cli import _LDIP_DEFAULTS

    made = BenchOptions(file="f", out="o")
    defaults = {k: getattr(made, k) for k in _LDIP_DEFAULTS}
    assert defaults == _LDIP_DEFAULTS
    assert set(_LDIP_DEFAULTS) == set(vars(made)) - {"file", "out", "digest", "indices"}
