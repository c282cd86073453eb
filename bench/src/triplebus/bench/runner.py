"""`triplebus bench ldip`: every task of an LDIP-format file through the full pipeline.

For each method (and run) a `Deployment` starts the recorder, N sim workers, the library,
simplifier, solver, summarizer and a supervisor with concurrency N as separate processes on
a private loopback hub; the controller submits N tasks at a time and scores each final state
against the goals our simulator re-grounded and, where the file has them, the published
goals. Each (method, run) gets its own directory with its MCAP log, process logs and library
data, so methods start from the same seed library and a library persists across epochs.

Every finished episode is appended (and flushed) to ``results.jsonl`` before the next one is
counted, so after a crash ``--resume DIR`` runs only what is missing. A resumed (method, run)
restarts its processes on the same library data and writes a second MCAP file next to the
first.
"""

from __future__ import annotations

import json
import random
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import msgspec
from triplebus.bench.metrics import Row, summarize, summary_table
from triplebus.bench.suite import BenchTask, Suite, load_suite

__all__ = ["LIBRARY_MODES", "BenchOptions", "library_sets", "read_rows", "run_bench", "score_row"]

LIBRARY_MODES: tuple[str, ...] = ("none", "append", "append-delete")
"""How the library changes during and between passes: not at all (learning off), append only
(no delete-by-similarity), append and delete demonstrations more similar than the threshold."""

LLM_ROLES = ("simplifier", "solver", "summarizer")


@dataclass
class BenchOptions:
    """Everything a benchmark run depends on (saved as `options.json` for `--resume`)."""

    file: str
    out: str
    runs: int = 1
    workers: int = 2
    backends: list[str] = field(default_factory=list)
    perception: bool = False
    limit: int | None = None
    seed: int | None = None
    methods: list[str] = field(default_factory=lambda: ["triple-s"])
    epochs: int = 0
    library_mode: Literal["none", "append", "append-delete"] = "append-delete"
    timeout: float = 180.0
    metric: Literal["l1", "l2"] = "l1"
    embedder: Literal["minilm", "hash"] = "minilm"

    def save(self, path: Path) -> None:
        path.write_text(json.dumps(asdict(self), indent=1), encoding="utf-8")

    @classmethod
    def load(cls, path: Path) -> BenchOptions:
        return cls(**json.loads(path.read_text(encoding="utf-8")))


def library_sets(mode: str) -> dict[str, list[str]]:
    """Config overrides (`--set`) per role for a library mode.

    ``none`` turns the Summary stage off; ``append`` has the supervisor append learned
    demonstrations without deleting similar ones; ``append-delete`` deletes those more similar
    than the library's threshold (the paper's mode).
    """
    if mode == "none":
        return {"supervisor": ["learn=false"]}
    if mode == "append":
        return {"supervisor": ["delete_similar=false"]}
    if mode == "append-delete":
        return {}
    raise ValueError(f"library mode {mode!r}: expected one of {LIBRARY_MODES}")


def read_rows(path: Path) -> list[Row]:
    """Rows of a `results.jsonl`; a cut-off last line (crash mid-write) is ignored."""
    if not path.is_file():
        return []
    rows = []
    dec = msgspec.json.Decoder(Row)
    for line in path.read_bytes().splitlines():
        if not line.strip():
            continue
        try:
            rows.append(dec.decode(line))
        except msgspec.DecodeError:
            continue
    return rows


def score_row(
    task: BenchTask,
    res: Any,
    *,
    method: str,
    run: int,
    epoch: int,
    suite: Suite,
    metric: Literal["l1", "l2"] = "l1",
    wall_s: float = 0.0,
) -> Row:
    """A `Row` from an `EpisodeResult` (or None when the bus gave no result)."""
    from triplebus.policy.scoring import SUCCESS_THRESHOLD, state_error

    executed = bool(res is not None and res.executed_ok)
    state = (res.final_state if res is not None else None) or suite.initial

    def err_of(goal: Any) -> float | None:
        if goal is None or state is None:
            return None
        try:
            return state_error(state, goal, norm=metric)
        except ValueError:  # the state lacks a scored object
            return None

    err, err_pub = err_of(task.goal), err_of(task.published)
    return Row(
        method=method,
        run=run,
        epoch=epoch,
        index=task.index,
        instruction=task.instruction,
        family=task.family,
        level=task.level,
        implicit=task.implicit,
        api_calls=task.api_calls,
        outcome=res.outcome if res is not None else "timeout",
        executed=executed,
        err=err,
        success=executed and err is not None and err < SUCCESS_THRESHOLD,
        err_published=err_pub,
        success_published=None if err_pub is None else executed and err_pub < SUCCESS_THRESHOLD,
        attempts=res.attempts if res is not None else 0,
        wall_s=wall_s,
        llm_s=res.llm_latency_s if res is not None else 0.0,
        tasks=list(res.tasks) if res is not None else [],
        code=res.code if res is not None else "",
        error=(res.error if res is not None else "no episode result from the bus"),
        learned=list(res.learned) if res is not None else [],
        library_version=res.library_version if res is not None else 0,
    )


def _backend_sets(backends: list[str]) -> dict[str, list[str]]:
    from triplebus.runtime.deployment import model_overrides

    sets: dict[str, list[str]] = {}
    for spec in backends:
        role, sep, backend = spec.partition("=")
        roles = (role,) if sep else LLM_ROLES
        for r in roles:
            sets.setdefault(r, []).extend(model_overrides(backend if sep else spec))
    return sets


def _merge(*parts: dict[str, list[str]]) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for p in parts:
        for k, v in p.items():
            out.setdefault(k, []).extend(v)
    return out


class _Progress:
    """A rich progress bar with the running SR, or nothing (tests, --json to a pipe)."""

    def __init__(self, console: Any, total: int, enabled: bool) -> None:
        self.total, self.done, self.succ = total, 0, 0
        self._bar: Any = None
        if enabled:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._bar = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                TimeRemainingColumn(),
                console=console,
            )
            self._job = self._bar.add_task("episodes", total=total)

    def __enter__(self) -> _Progress:
        if self._bar is not None:
            self._bar.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._bar is not None:
            self._bar.stop()

    def stage(self, text: str) -> None:
        if self._bar is not None:
            self._bar.update(self._job, description=text)

    def add(self, row: Row, label: str) -> None:
        self.done += 1
        self.succ += int(row.success)
        if self._bar is not None:
            sr = self.succ / self.done
            self._bar.update(self._job, advance=1, description=f"{label}  SR {sr:.1%}")


def _deployment(opts: BenchOptions, method: str, run_dir: Path) -> Any:
    from triplebus.agents.supervisor import METHODS
    from triplebus.runtime.deployment import Deployment, DeploymentConfig, ProcSpec, free_hub

    n = max(1, opts.workers)
    roles = [
        "recorder",
        "sim",
        *(["perception"] if opts.perception else []),
        "library",
        "simplifier",
        "solver",
        "summarizer",
        "supervisor",
    ]
    procs = [ProcSpec(role=r, count=n if r == "sim" else 1) for r in roles]
    cfg = DeploymentConfig(
        ns=f"bench{random.randrange(1 << 30):x}",
        hub=free_hub(),
        run_dir=str(run_dir),
        processes=procs,
        ready_timeout_s=300.0,
    )
    sup = [
        f"concurrency={n}",
        f"metric={opts.metric}",
        f"perception={str(opts.perception).lower()}",
    ]
    sets = _merge(
        {
            "supervisor": sup,
            "library": [f"embedder={opts.embedder}"],
            # The solver and simplifier each serve up to n episodes at once.
            "solver": [f"concurrency={n}"],
            "simplifier": [f"concurrency={n}"],
        },
        library_sets(opts.library_mode),
        _backend_sets(opts.backends),
    )
    prompt = METHODS[method].solver_prompt
    if prompt:
        # One deployment per method, so the method's solver prompt is the solver's config.
        sets.setdefault("solver", []).append(f"prompt_version={prompt}")
    return Deployment(cfg, sets)


def _library_version(node: Any) -> dict[str, Any]:
    from triplebus.runtime import TriplebusError
    from triplebus.schemas import LibraryVersion, LibraryVersionRequest

    try:
        rep = node.request("library", LibraryVersionRequest(header=node.header()), timeout=30.0)
    except TriplebusError as exc:
        return {"error": str(exc)}
    if not isinstance(rep, LibraryVersion):
        return {"error": f"library answered {type(rep).__name__}"}
    from triplebus.policy.api import BUILTIN_API_NAMES

    builtin = BUILTIN_API_NAMES
    return {
        "version": rep.version,
        "n_demos": rep.n_demos,
        "n_apis": rep.n_apis,
        "apis": list(rep.apis),
        "learned": [a for a in rep.apis if a not in builtin],
    }


def _order_indices(opts: BenchOptions) -> list[int]:
    """Task indices in run order: file order, or shuffled by `seed`; then `limit`."""
    n = len(json.loads(Path(opts.file).read_text(encoding="utf-8")))
    idx = list(range(n))
    if opts.seed is not None:
        random.Random(opts.seed).shuffle(idx)
    return idx[: opts.limit] if opts.limit else idx


def _order(suite: Suite, opts: BenchOptions) -> list[BenchTask]:
    return [suite.tasks[i] for i in _order_indices(opts)]


def run_bench(
    opts: BenchOptions,
    *,
    console: Any = None,
    progress: bool = True,
    on_row: Callable[[Row], None] | None = None,
) -> dict[str, Any]:
    """Run (or resume) a benchmark and write results.jsonl / results.json / report.md.

    Returns:
        The figures written to `results.json`.

    Raises:
        ValueError: an unknown method or library mode.
        RuntimeError: the processes did not come up (names them and their logs).
    """
    from rich.console import Console
    from triplebus.agents.supervisor import METHODS
    from triplebus.bench.report import write_report
    from triplebus.runtime import TriplebusError
    from triplebus.runtime.deployment import submit

    console = console or Console(stderr=True)
    unknown = [m for m in opts.methods if m not in METHODS]
    if unknown:
        raise ValueError(f"unknown method(s) {unknown}; known: {sorted(METHODS)}")
    library_sets(opts.library_mode)  # validates the mode
    out = Path(opts.out)
    out.mkdir(parents=True, exist_ok=True)
    opts.save(out / "options.json")
    t_start = time.monotonic()

    with console.status("re-grounding goals in our simulator (cached per file hash)…"):
        order = _order_indices(opts)
        suite = load_suite(
            opts.file, cache_dir=out, workers=max(1, min(opts.workers, 4)), only=order
        )
    reground_s = time.monotonic() - t_start
    tasks = _order(suite, opts)
    jsonl = out / "results.jsonl"
    rows = read_rows(jsonl)
    raw = jsonl.read_bytes() if jsonl.is_file() else b""
    if raw.count(b"\n") != len(rows) or (raw and not raw.endswith(b"\n")):
        # A crash mid-write left a partial line: keep only whole rows, so appending is safe.
        jsonl.write_bytes(b"".join(msgspec.json.encode(r) + b"\n" for r in rows))
    done = {r.key() for r in rows}
    lock = threading.Lock()
    libraries: list[dict[str, Any]] = _read_jsonl(out / "library.jsonl")
    walls: dict[str, float] = {}
    total = len(tasks) * len(opts.methods) * opts.runs * (opts.epochs + 1)

    with _Progress(console, total, progress) as bar, jsonl.open("ab") as sink:
        for _ in rows:
            bar.done += 1
        bar.succ = sum(1 for r in rows if r.success)
        for method in opts.methods:
            for run in range(opts.runs):
                todo = [
                    (e, t)
                    for e in range(opts.epochs + 1)
                    for t in tasks
                    if (method, run, e, t.index) not in done
                ]
                if not todo:
                    continue
                run_dir = out / method / f"run{run}"
                dep = _deployment(opts, method, run_dir)
                t_dep = time.monotonic()
                with dep.controller() as node:
                    dep.start()
                    try:
                        bar.stage(f"{method} run {run}: starting processes")
                        dep.wait_ready(node)
                        start = _library_version(node)
                        seeded = set(start.get("apis", []))
                        if not any(
                            x.get("method") == method
                            and x.get("run") == run
                            and x.get("epoch") == -1
                            for x in libraries
                        ):
                            _log_library(
                                out,
                                libraries,
                                {"method": method, "run": run, "epoch": -1, **start, "new": []},
                            )
                        for epoch in range(opts.epochs + 1):
                            pending = [t for e, t in todo if e == epoch]
                            label = f"{method} r{run} e{epoch}"

                            def one(
                                task: BenchTask,
                                epoch: int = epoch,
                                label: str = label,
                                method: str = method,
                                run: int = run,
                            ) -> None:
                                t0 = time.monotonic()
                                goal = task.goal or task.published
                                try:
                                    res = submit(
                                        node,
                                        task.instruction,
                                        task_id=f"{suite.digest[:8]}-{task.index}",
                                        timeout=opts.timeout,
                                        goal=goal,
                                        method=method,
                                        perception=opts.perception,
                                        scene=suite.scene,
                                        layout_seed=task.layout_seed,
                                    )
                                except TriplebusError:
                                    res = None
                                row = score_row(
                                    task,
                                    res,
                                    method=method,
                                    run=run,
                                    epoch=epoch,
                                    suite=suite,
                                    metric=opts.metric,
                                    wall_s=time.monotonic() - t0,
                                )
                                with lock:
                                    sink.write(msgspec.json.encode(row) + b"\n")
                                    sink.flush()
                                    rows.append(row)
                                    bar.add(row, label)
                                if on_row is not None:
                                    on_row(row)

                            if pending:
                                with ThreadPoolExecutor(max_workers=max(1, opts.workers)) as ex:
                                    list(ex.map(one, pending))
                            lib = {
                                "method": method,
                                "run": run,
                                "epoch": epoch,
                                **_library_version(node),
                            }
                            # APIs learned in this deployment (a resumed one counts from restart).
                            lib["new"] = [a for a in lib.get("apis", []) if a not in seeded]
                            _log_library(out, libraries, lib)
                    finally:
                        dep.stop()
                walls[f"{method}/run{run}"] = time.monotonic() - t_dep

    keys = {(t.index) for t in tasks}
    selected = [r for r in rows if r.index in keys and r.method in opts.methods]
    figures = summary_table(selected)
    figures.update(
        {
            "file": str(Path(opts.file).resolve()),
            "digest": suite.digest,
            "scene": suite.scene,
            "tasks": len(tasks),
            "episodes": len(selected),
            "options": asdict(opts),
            "reground_fidelity": suite.fidelity,
            "reground_failures": [t.index for t in suite.tasks if t.goal is None],
            "wall_time_s": time.monotonic() - t_start,
            "reground_wall_s": reground_s,
            "deployment_wall_s": walls,
            "library": libraries,
            "mcap": sorted(str(p.relative_to(out)) for p in out.glob("*/run*/*.mcap")),
        }
    )
    if selected:
        figures["headline"] = msgspec.to_builtins(
            summarize([r for r in selected if r.epoch == max(x.epoch for x in selected)])
        )
    (out / "results.json").write_text(json.dumps(figures, indent=1), encoding="utf-8")
    write_report(out, figures, selected)
    return figures


def _log_library(out: Path, libraries: list[dict[str, Any]], lib: dict[str, Any]) -> None:
    libraries.append(lib)
    with (out / "library.jsonl").open("a", encoding="utf-8") as f:
        f.write(json.dumps(lib) + "\n")


def _read_jsonl(path: Path) -> list[dict[str, Any]]:
    if not path.is_file():
        return []
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out
