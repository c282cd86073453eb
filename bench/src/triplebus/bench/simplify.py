"""`triplebus bench simplifier RUN_DIR`: the simplify stage alone, scored against the goals.

A `bench ldip` run directory holds what it takes: the task file and indices (`options.json`),
the goals it scored against (the re-grounded cache), and in its MCAP logs the
`SimplifyRequest` each episode sent (the instruction and the scene the simplifier saw).
`triplebus.bench.plans` follows a plan's tasks on that scene and compares the result with
the goal, so:

- without a backend, the plans the run recorded are scored, beside whether the episode
  succeeded: a failed episode with a right plan failed after the simplify stage;
- with `--backend openai:MODEL@URL`, every request is sent again to that model through the
  simplifier's own prompt and parser, once per `--versions` template, and each version's
  plans are scored: a prompt change measured in seconds per task instead of minutes per
  episode.
"""

from __future__ import annotations

import functools
import statistics
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from types import MappingProxyType
from typing import Any

import msgspec
from triplebus.bench.plans import PlanScore, score_plan
from triplebus.bench.runner import read_rows
from triplebus.bench.suite import BenchTask, file_digest, load_suite
from triplebus.schemas import ModelConfig, SimplifyRequest
from triplebus.schemas.errors import TriplebusError
from triplebus.services.recorder import LogReadError, read_messages
from triplebus.services.sim import UnknownSceneError, load_scene

__all__ = [
    "RunUnreadable",
    "format_table",
    "plot",
    "read_simplify_requests",
    "run_bench",
    "score_recorded",
]


class RunUnreadable(TriplebusError):
    """The directory given to `bench simplifier` is not a readable `bench ldip` run."""


def read_simplify_requests(method_dir: Path) -> dict[str, SimplifyRequest]:
    """The first `SimplifyRequest` of each instruction in the MCAP logs of one method of a run
    (its runs and epochs see the same scenes; a log still being written, or cut off by a
    kill, is read up to where it ends).

    Raises:
        RunUnreadable: a log cannot be read.
    """
    found: dict[str, SimplifyRequest] = {}
    for path in sorted(method_dir.glob("run*/*.mcap")):
        try:
            for _key, _ns, msg in read_messages(path):
                if isinstance(msg, SimplifyRequest):
                    found.setdefault(msg.instruction, msg)
        except LogReadError as e:
            raise RunUnreadable(f"cannot read simplify requests from {path}: {e}") from e
    return found


def _load(
    run_dir: Path, method: str
) -> tuple[list[BenchTask], dict[str, SimplifyRequest], list[int]]:
    """The run's tasks that have a goal and a recorded request, those requests, and the
    indices of the run's tasks that have not (no goal, or not run yet)."""
    opts_path = run_dir / "options.json"
    try:
        opts = msgspec.json.decode(opts_path.read_bytes())
        file, indices, digest = str(opts["file"]), list(opts["indices"]), str(opts["digest"])
    except (OSError, msgspec.DecodeError, KeyError, TypeError) as e:
        raise RunUnreadable(f"{run_dir} is not a `bench ldip` run ({opts_path}: {e!r})") from e
    try:
        now = file_digest(file)
    except OSError as e:
        raise RunUnreadable(f"the run's task file {file} cannot be read: {e}") from e
    if now != digest:  # the goals on record are another file's: never re-ground silently
        raise RunUnreadable(f"the run's task file {file} has changed since the run")
    suite = load_suite(file, cache_dir=run_dir, only=indices, workers=1)
    if not (run_dir / method).is_dir():
        raise RunUnreadable(f"the run has no episodes of method {method!r} ({run_dir / method})")
    requests = read_simplify_requests(run_dir / method)
    if not requests:
        raise RunUnreadable(f"no SimplifyRequest in {run_dir / method} (a method without one?)")
    tasks = [suite.tasks[i] for i in indices]
    ok = [t for t in tasks if t.goal is not None and t.instruction in requests]
    return ok, requests, [t.index for t in tasks if t not in ok]


@functools.cache  # read once per scene, not once per plan scored
def _masses(scene: str) -> Mapping[str, float]:
    """The true masses of a scene's objects (what a mass choice is decided by)."""
    try:
        return MappingProxyType({o.name: o.mass for o in load_scene(scene).objects})
    except UnknownSceneError:
        return MappingProxyType({})


def _verdict(score: PlanScore) -> str:
    if score.right:
        return "right"
    if not score.forms:
        return "unknown form"
    if not score.objects:
        return "wrong objects"
    if not score.placements:
        return "wrong placement"
    return "wrong gripper"


def _score_all(
    tasks: Sequence[BenchTask],
    requests: dict[str, SimplifyRequest],
    plan_of: Callable[[BenchTask, SimplifyRequest], tuple[list[str], str] | None],
) -> list[dict[str, Any]]:
    out = []
    for task in tasks:
        req = requests[task.instruction]
        if task.goal is None:  # `_load` keeps only tasks with a goal
            continue
        got = plan_of(task, req)
        if got is None:
            continue
        plan, error = got
        entry: dict[str, Any] = {"index": task.index, "level": task.level, "tasks": plan}
        if error:
            entry.update(verdict="no answer", error=error)
        else:
            score = score_plan(plan, req.scene, task.goal, masses=_masses(req.scene.scene))
            entry.update(
                verdict=_verdict(score),
                moved_by_goal=list(score.moved_by_goal),
                moved_by_plan=list(score.moved_by_plan),
            )
        out.append(entry)
    return out


def _summary(entries: list[dict[str, Any]]) -> dict[str, Any]:
    levels = sorted({e["level"] for e in entries})
    verdicts: dict[str, int] = {}
    for e in entries:
        verdicts[e["verdict"]] = verdicts.get(e["verdict"], 0) + 1
    return {
        "tasks": len(entries),
        "right": verdicts.get("right", 0),
        "verdicts": verdicts,
        "by_level": {
            str(lv): [
                sum(1 for e in entries if e["level"] == lv and e["verdict"] == "right"),
                sum(1 for e in entries if e["level"] == lv),
            ]
            for lv in levels
        },
        "plans": entries,
    }


def score_recorded(run_dir: str | Path, method: str = "triple-s") -> dict[str, Any]:
    """Score the plans `method`'s episodes recorded (run 0, the first pass over the suite),
    beside each episode's success."""
    run_dir = Path(run_dir)
    tasks, requests, skipped = _load(run_dir, method)
    rows = {
        r.index: r
        for r in read_rows(run_dir / "results.jsonl")
        if r.method == method and r.run == 0 and r.epoch == 0
    }

    def recorded(task: BenchTask, _req: SimplifyRequest) -> tuple[list[str], str] | None:
        row = rows.get(task.index)
        return None if row is None else (list(row.tasks), "")

    entries = _score_all(tasks, requests, recorded)
    for e in entries:
        e["success"] = rows[e["index"]].success
    fig = _summary(entries)
    fig.update(
        skipped=skipped + [t.index for t in tasks if t.index not in rows],
        run=str(run_dir),
        method=method,
        source="recorded",
        successes=sum(1 for e in entries if e["success"]),
        right_and_failed=[
            e["index"] for e in entries if e["verdict"] == "right" and not e["success"]
        ],
        wrong_and_succeeded=[
            e["index"] for e in entries if e["verdict"] != "right" and e["success"]
        ],
    )
    return fig


def run_bench(
    run_dir: str | Path,
    cfg: ModelConfig,
    versions: Sequence[str],
    *,
    method: str = "triple-s",
    limit: int = 0,
    progress: bool = True,
) -> dict[str, Any]:
    """Ask `cfg`'s model again for every request `method` recorded, once per template version.

    Raises:
        RunUnreadable: not a readable run, or a version the simplifier does not have.
    """
    from triplebus.agents.simplifier.prompt import PROMPT
    from triplebus.llm import LLMConfigError

    for version in versions:  # before any call: a typo would otherwise make every answer fail
        try:
            PROMPT.version_label(version)
        except LLMConfigError as e:
            raise RunUnreadable(f"simplifier prompt {version!r}: {e}") from e
    run_dir = Path(run_dir)
    tasks, requests, skipped = _load(run_dir, method)
    tasks = tasks[: limit or None]
    return {
        "run": str(run_dir),
        "skipped": skipped,
        "model": cfg.model,
        "base_url": cfg.base_url,
        "source": "model",
        "variants": [_ask_version(cfg, v, tasks, requests, progress) for v in versions],
    }


def _ask_version(
    cfg: ModelConfig,
    version: str,
    tasks: Sequence[BenchTask],
    requests: dict[str, SimplifyRequest],
    progress: bool,
) -> dict[str, Any]:
    from triplebus.agents.simplifier.prompt import PROMPT, parse_answer
    from triplebus.llm import ExchangeRecord, LLMClient, LLMError

    records: list[ExchangeRecord] = []
    client = LLMClient(cfg, role="simplifier", on_exchange=records.append)
    latencies: list[float] = []
    answers: dict[int, str] = {}  # what the model wrote, whole (v5: its objects list too)

    def ask(task: BenchTask, req: SimplifyRequest) -> tuple[list[str], str]:
        if progress:
            print(f"  {version}: {len(latencies) + 1}/{len(tasks)} (#{task.index})",
                  file=sys.stderr, flush=True)  # fmt: skip
        t = time.monotonic()
        try:
            reply = client.ask(PROMPT, req, version=version)
            answers[task.index] = reply.text
            answer = reply.parse(parse_answer)
        except LLMError as e:
            answers.setdefault(task.index, str(getattr(e, "raw", "") or ""))
            return [], f"{type(e).__name__}: {e}"
        finally:
            latencies.append(time.monotonic() - t)
        return answer.tasks, ""

    t0 = time.monotonic()
    try:
        entries = _score_all(tasks, requests, ask)
    finally:
        client.close()
    for e in entries:
        e["answer"] = answers.get(e["index"], "")
    ok = [r for r in records if not r.error]
    fig = _summary(entries)
    fig.update(
        version=version,
        calls=len(records),
        prompt_tokens_mean=statistics.fmean(r.prompt_tokens for r in ok) if ok else 0.0,
        answer_tokens_mean=statistics.fmean(r.completion_tokens for r in ok) if ok else 0.0,
        latency_s_median=statistics.median(latencies) if latencies else 0.0,
        wall_s=time.monotonic() - t0,
    )
    return fig


def format_table(fig: dict[str, Any]) -> str:
    """The figures as plain text: one column per version (or the recorded plans)."""
    vs = fig["variants"] if fig["source"] == "model" else [fig]
    names = [v.get("version", f"{fig.get('method')} (recorded)") for v in vs]
    levels = sorted({lv for v in vs for lv in v["by_level"]}, key=int)
    verdicts = sorted({k for v in vs for k in v["verdicts"]})
    rows: list[tuple[str, Callable[[dict[str, Any]], object]]] = [
        ("tasks", lambda v: v["tasks"]),
        ("plans right", lambda v: f"{v['right']} ({100 * v['right'] / max(v['tasks'], 1):.0f}%)"),
    ]

    def level(lv: str) -> Callable[[dict[str, Any]], object]:
        return lambda v: "/".join(map(str, v["by_level"].get(lv, "-")))

    def verdict(k: str) -> Callable[[dict[str, Any]], object]:
        return lambda v: v["verdicts"].get(k, 0)

    rows += [(f"  level {lv}", level(lv)) for lv in levels]
    rows += [(f"  {k}", verdict(k)) for k in verdicts]
    if fig["source"] == "model":
        rows += [
            ("prompt tokens (mean)", lambda v: f"{v['prompt_tokens_mean']:.0f}"),
            ("answer tokens (mean)", lambda v: f"{v['answer_tokens_mean']:.0f}"),
            ("latency p50 (s)", lambda v: f"{v['latency_s_median']:.1f}"),
        ]
    width = max(len(r[0]) for r in rows) + 2
    col = max(14, *(len(n) + 2 for n in names))
    head = (
        f"{fig.get('model', '')} at {fig.get('base_url', '')}"
        if fig["source"] == "model"
        else (
            f"{fig['run']}: {fig['successes']} episode(s) succeeded; right plan but failed: "
            f"{fig['right_and_failed'] or '—'}; wrong plan but succeeded: "
            f"{fig['wrong_and_succeeded'] or '—'}"
        )
    )
    if fig.get("skipped"):
        head += f"\n(not scored, no goal or no recorded request: {fig['skipped']})"
    out = [head, "".ljust(width) + "".join(n.rjust(col) for n in names)]
    for label, get in rows:
        out.append(label.ljust(width) + "".join(str(get(v)).rjust(col) for v in vs))
    for name, v in zip(names, vs, strict=True):
        for e in v["plans"]:
            if e["verdict"] != "right":
                why = e.get("error") or (
                    f"goal moves {e['moved_by_goal']}, plan {e['moved_by_plan']}"
                )
                out.append(f"{name} #{e['index']}: {e['verdict']}: {e['tasks']} ({why})")
    return "\n".join(out)


def plot(fig: dict[str, Any], path: str | Path) -> Path:
    """A PNG: the share of plans right per complexity level (top) and why the others were
    wrong (bottom), one bar group per version (or the recorded plans)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    vs = fig["variants"] if fig["source"] == "model" else [fig]
    names = [v.get("version", f"{fig.get('method')} (recorded)") for v in vs]
    levels = sorted({lv for v in vs for lv in v["by_level"]}, key=int)
    verdicts = sorted({k for v in vs for k in v["verdicts"]}, key=lambda k: (k != "right", k))
    out, (top, bottom) = plt.subplots(2, 1, figsize=(max(6.0, 0.8 * len(levels) + 3), 6.5))
    x = np.arange(len(levels))
    width = 0.8 / max(1, len(vs))
    for i, (name, v) in enumerate(zip(names, vs, strict=True)):
        share = [v["by_level"][lv][0] / max(v["by_level"][lv][1], 1) for lv in levels]
        top.bar(x + (i - (len(vs) - 1) / 2) * width, share, width, label=name)
    top.set_xticks(x, [f"L{lv}" for lv in levels])
    top.set_ylim(0, 1.05)
    top.set_ylabel("plans right")
    top.set_title("Simplifier plans against the goals, per complexity level")
    top.legend(fontsize=8)
    left = np.zeros(len(vs))
    for k in verdicts:
        n = np.array([v["verdicts"].get(k, 0) for v in vs], dtype=float)
        bottom.barh(names, n, left=left, label=k)
        left += n
    bottom.set_xlabel("tasks")
    bottom.legend(fontsize=8, ncol=3)
    out.tight_layout()
    path = Path(path)
    out.savefig(path, dpi=90)
    plt.close(out)
    return path
