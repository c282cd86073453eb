"""`triplebus bench ldip`: every task of an LDIP-format file through the full pipeline.

For each method (and run) a `Deployment` starts the recorder, N sim workers, the library,
simplifier, solver, summarizer and a supervisor with concurrency N (and, with
`model_service`, a `triplebus-llm` model service the roles name) as separate processes on a
private loopback hub; the controller submits N tasks at a time and scores each final state
against the goals our simulator re-grounded and, where the file has them, the published
goals. Each (method, run) gets its own directory with its MCAP log, process logs and library
data, so methods start from the same seed library and a library persists across epochs.

**Long runs.** Every finished episode is appended to ``results.jsonl`` (flushed and synced)
before the next one is counted, and the figures and the report are rewritten after every
(method, run), so a run can stop at any time:

- SIGINT/SIGTERM (`should_stop`): no new episode is submitted, the deployment is stopped,
  episodes in flight are discarded (they run again on resume), the report is written from
  what finished, and `BenchInterrupted` is raised;
- the process killed: its deployment's processes die with it (`PR_SET_PDEATHSIG`), a line cut
  off mid-write is dropped on resume;
- a process of the deployment exiting (a crashed model service, say) or the supervisor leaving
  the bus stops the run with an error instead of scoring every later episode as a failure.

Running again with the same options and ``--out`` (or ``--resume DIR``) runs only the
(method, run, epoch, task) episodes that are missing, on the task order saved in
``options.json`` when the run started. Other options than the saved ones are refused
(`ResumeMismatch`), except ``workers``. A resumed (method, run) restarts its processes on the
same library data and writes another MCAP file next to the first.
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import random
import subprocess
import threading
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import asdict, dataclass, field, fields, replace
from datetime import datetime
from pathlib import Path
from typing import IO, Any, Literal

import msgspec
from triplebus.bench.costs import llm_usage_of
from triplebus.bench.metrics import Row, summarize, summary_table
from triplebus.bench.suite import BenchTask, Suite, file_digest, load_suite

__all__ = [
    "LIBRARY_MODES",
    "LLM_ROLES",
    "RESUME_MAY_DIFFER",
    "BenchInterrupted",
    "BenchOptions",
    "ResumeMismatch",
    "analyse",
    "code_version",
    "library_sets",
    "option_differences",
    "read_rows",
    "role_sets",
    "run_bench",
    "score_row",
]

LIBRARY_MODES: tuple[str, ...] = ("none", "append", "append-delete")
"""How the library changes during and between passes: not at all (learning off), append only
(no delete-by-similarity), append and delete demonstrations more similar than the threshold."""

LLM_ROLES = ("simplifier", "solver", "summarizer")

RESUME_MAY_DIFFER: frozenset[str] = frozenset({"out", "workers"})
"""Options a resumed run may change (throughput only); every other one must be the saved one."""

_DERIVED = frozenset({"digest", "indices"})  # filled in when the run starts

# How each option is spelled on the command line (for the messages of `ResumeMismatch`).
_FLAG = {
    "file": "FILE",
    "runs": "--runs",
    "backends": "--backend",
    "perception": "--perception",
    "limit": "--limit",
    "seed": "--seed",
    "per_level": "--per-level",
    "methods": "--method/--compare",
    "epochs": "--epochs",
    "library_mode": "--library-mode",
    "timeout": "--timeout",
    "metric": "--metric",
    "embedder": "--embedder",
    "sets": "--set",
    "model_service": "--model-service",
}


@dataclass
class BenchOptions:
    """Everything a benchmark run depends on (saved as `options.json`, checked on resume).

    `per_level` picks a stratified subset (`triplebus.bench.subset`); `sets` are config
    overrides ``[ROLE:]PATH=VALUE`` (without ROLE: the three LLM roles); `model_service` is a
    `triplebus-llm` config started in every deployment (role ``llm``). `digest` (the file's
    sha256) and `indices` (the task order) are filled in when the run starts.
    """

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
    per_level: int | None = None
    sets: list[str] = field(default_factory=list)
    model_service: str = ""
    digest: str = ""
    indices: list[int] = field(default_factory=list)

    def save(self, path: Path) -> None:
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(asdict(self), indent=1), encoding="utf-8")
        tmp.replace(path)

    @classmethod
    def load(cls, path: Path) -> BenchOptions:
        return cls(**json.loads(path.read_text(encoding="utf-8")))


class ResumeMismatch(ValueError):
    """A run directory holds a run started with other options (or another task file)."""

    def __init__(self, out: str | Path, differences: list[str]) -> None:
        super().__init__(
            f"{out} holds a run started with other options: {'; '.join(differences)}. Resume "
            f"it with its own options (`triplebus bench ldip --resume {out}`, which may change "
            "only --workers), or start a new run with another --out"
        )
        self.out, self.differences = str(out), differences


class BenchInterrupted(Exception):
    """The run was stopped (SIGINT/SIGTERM) before it finished; what finished is saved and
    `figures` (also written to `results.json`) hold it."""

    def __init__(self, figures: dict[str, Any]) -> None:
        done, total = figures.get("episodes", 0), figures.get("planned_episodes", 0)
        super().__init__(f"interrupted after {done} of {total} episodes")
        self.figures = figures


class _Stop(Exception):
    """Internal: the stop was asked for while waiting (start-up, re-grounding)."""


def option_differences(saved: BenchOptions, given: BenchOptions) -> list[str]:
    """What differs between a run's saved options and the given ones, as messages, ignoring
    `RESUME_MAY_DIFFER` and the derived fields; the file is compared by content (sha256), so a
    moved copy of the same file is the same file."""
    out = []
    for f in fields(BenchOptions):
        name = f.name
        if name in RESUME_MAY_DIFFER or name in _DERIVED:
            continue
        a, b = getattr(saved, name), getattr(given, name)
        if name == "file" and not saved.digest:  # a run directory from before digests
            if Path(a).resolve() != Path(b).resolve():
                out.append(f"FILE {a} there, {b} given")
            continue
        if name == "file":
            b_digest = file_digest(b) if Path(b).is_file() else "(no such file)"
            if b_digest != saved.digest:
                what = "" if Path(a).resolve() == Path(b).resolve() else f" ({b})"
                out.append(
                    f"the task file{what} is not the one the run started with "
                    f"(sha256 {saved.digest[:16]} there, {b_digest[:16]} now)"
                )
            continue
        if a != b:
            out.append(f"{_FLAG.get(name, name)} {_show(a)} there, {_show(b)} given")
    return out


def _show(v: Any) -> str:
    if isinstance(v, list):
        return ",".join(map(str, v)) or "(none)"
    return "(none)" if v is None or v == "" else str(v)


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


def role_sets(specs: list[str]) -> dict[str, list[str]]:
    """``[ROLE:]PATH=VALUE`` overrides per role (no ROLE: the three LLM roles).

    Raises:
        ValueError: no ``=``, or an unknown role.
    """
    from triplebus.runtime.deployment import MODULES

    out: dict[str, list[str]] = {}
    for spec in specs:
        key, eq, value = spec.partition("=")
        role, colon, path = key.partition(":") if ":" in key else ("", "", key)
        if not eq or not path:
            raise ValueError(f"--set {spec!r}: expected [ROLE:]PATH=VALUE")
        if colon and role not in MODULES:
            raise ValueError(f"--set {spec!r}: unknown role {role!r}; roles: {sorted(MODULES)}")
        for r in (role,) if colon else LLM_ROLES:
            out.setdefault(r, []).append(f"{path}={value}")
    return out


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
    learning: Any = None,
) -> Row:
    """A `Row` from an `EpisodeResult` (or None when the bus gave no result)."""
    from triplebus.bench.failures import NO_RESULT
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
        error=(res.error if res is not None else NO_RESULT),
        learned=list(res.learned) if res is not None else [],
        library_version=res.library_version if res is not None else 0,
        stage_s=dict(res.stage_latency_s) if res is not None else {},
        llm=llm_usage_of(res) if res is not None else {},
        models=dict(getattr(res, "models", {}) or {}) if res is not None else {},
        unresolved=list(getattr(res, "unresolved", []) or []) if res is not None else [],
        learning=learning,
    )


def _backend_sets(backends: list[str]) -> dict[str, list[str]]:
    """`--backend [ROLE=]SPEC` -> overrides; SPEC is what `model_overrides` takes, or
    ``service:INSTANCE``: the `triplebus-llm` instance of `--model-service` (llama.cpp's
    server, so constrained JSON is asked for in its ``json_object`` form)."""
    from triplebus.runtime.deployment import model_overrides

    sets: dict[str, list[str]] = {}
    for spec in backends:
        role, sep, backend = spec.partition("=")
        roles = (role,) if sep else LLM_ROLES
        backend = backend if sep else spec
        kind, _, instance = backend.partition(":")
        if kind == "service" and instance:
            over = ["model.backend=openai", f"model.service={instance}",
                    "model.json_format=json_object"]  # fmt: skip
        else:
            over = model_overrides(backend)
        for r in roles:
            sets.setdefault(r, []).extend(over)
    return sets


def _merge(*parts: dict[str, list[str]]) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for p in parts:
        for k, v in p.items():
            out.setdefault(k, []).extend(v)
    return out


def _deployment(opts: BenchOptions, method: str, run_dir: Path) -> Any:
    from triplebus.agents.supervisor import METHODS
    from triplebus.runtime.deployment import Deployment, DeploymentConfig, ProcSpec, free_hub

    n = max(1, opts.workers)
    roles = [
        "recorder",
        "sim",
        *(["perception"] if opts.perception else []),
        "library",
        *(["llm"] if opts.model_service else []),
        "simplifier",
        "solver",
        "summarizer",
        "supervisor",
    ]
    procs = [
        ProcSpec(
            role=r,
            count=n if r == "sim" else 1,
            config=str(Path(opts.model_service).resolve()) if r == "llm" else "",
        )
        for r in roles
    ]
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
        role_sets(opts.sets),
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


def _prepare(opts: BenchOptions, out: Path) -> tuple[BenchOptions, dict[str, Any], bool]:
    """The options to run with, the task selection, and whether a run is being resumed.

    A new run resolves its task order (`triplebus.bench.subset`) and saves `options.json` and
    `subset.json`; a directory with `options.json` is resumed when the options agree.
    """
    from triplebus.bench.subset import select, task_levels

    saved_path = out / "options.json"
    saved: BenchOptions | None = None
    if saved_path.is_file():
        saved = BenchOptions.load(saved_path)
        diffs = option_differences(saved, opts)
        if diffs:
            raise ResumeMismatch(out, diffs)
        opts = replace(opts, digest=saved.digest, indices=list(saved.indices))
        resumed = True
    else:
        resumed = False
    if not opts.digest:
        opts.digest = file_digest(opts.file)
    subset_path = out / "subset.json"
    subset: dict[str, Any] = {}
    if subset_path.is_file():
        subset = json.loads(subset_path.read_text(encoding="utf-8"))
    if not opts.indices:
        raw = json.loads(Path(opts.file).read_text(encoding="utf-8"))
        levels = task_levels(opts.file) if opts.per_level is not None else None
        sel = select(
            len(raw), levels=levels, per_level=opts.per_level, seed=opts.seed, limit=opts.limit
        )
        opts.indices = sel.order
        subset = {
            "how": sel.how,
            "per_level": sel.per_level,
            "seed": sel.seed,
            "by_level": {str(k): v for k, v in sel.by_level.items()},
            "order": sel.order,
        }
        subset_path.write_text(json.dumps(subset, indent=1), encoding="utf-8")
    if saved is None or not saved.indices or not saved.digest:
        opts.save(saved_path)
    return opts, subset, resumed


def _repair_jsonl(jsonl: Path, rows: list[Row]) -> None:
    raw = jsonl.read_bytes() if jsonl.is_file() else b""
    if raw.count(b"\n") != len(rows) or (raw and not raw.endswith(b"\n")):
        # A crash mid-write left a partial line: keep only whole rows, so appending is safe.
        tmp = jsonl.with_suffix(".tmp")
        tmp.write_bytes(b"".join(msgspec.json.encode(r) + b"\n" for r in rows))
        tmp.replace(jsonl)


@dataclass
class _Run:
    """State of one `run_bench` call shared by its deployments."""

    opts: BenchOptions
    out: Path
    suite: Suite
    tasks: list[BenchTask]
    rows: list[Row]
    libraries: list[dict[str, Any]]
    sink: IO[bytes]
    bar: Any
    should_stop: Callable[[], bool]
    on_row: Callable[[Row], None] | None
    session: str
    lock: threading.Lock = field(default_factory=threading.Lock)

    def stopping(self) -> bool:
        return self.should_stop()

    def write(self, row: Row) -> None:
        with self.lock:
            self.sink.write(msgspec.json.encode(row) + b"\n")
            self.sink.flush()
            os.fsync(self.sink.fileno())
            self.rows.append(row)
            self.bar.add(row)


def _dead(dep: Any) -> list[tuple[str, int]]:
    return [(name, p.returncode) for name, p, _ in dep.procs if p.poll() is not None]


def _last_words(dep: Any, lines: int = 6) -> str:
    """The last lines of the log of every process of `dep` that exited (why it did)."""
    out = []
    for name, p, log in dep.procs:
        if p.poll() is None:
            continue
        try:
            text = Path(log.name).read_text(encoding="utf-8", errors="replace")
        except (OSError, TypeError):
            continue
        tail = "\n".join(f"    {line}" for line in text.strip().splitlines()[-lines:])
        out.append(f"  {name} (exit status {p.returncode}), {log.name}:\n{tail}")
    return "\n".join(out)


def _run_deployment(ctx: _Run, method: str, run: int, todo: list[tuple[int, BenchTask]]) -> None:
    """One (method, run): start its processes, run the missing episodes epoch by epoch, log
    the library after each epoch, stop the processes (also when interrupted)."""
    from triplebus.bench.learning import LearningLog
    from triplebus.runtime import NoPeer, PeerLost, TriplebusError
    from triplebus.runtime.deployment import submit

    opts, suite = ctx.opts, ctx.suite
    run_dir = ctx.out / method / f"run{run}"
    dep = _deployment(opts, method, run_dir)
    halt = threading.Event()  # no more episodes: interrupted, or the deployment broke
    broken: list[str] = []
    inflight: list[Future[None]] = []
    t_dep = time.monotonic()
    ran = 0
    complete = False

    def ready_progress(_done: int, _total: int) -> None:
        if ctx.stopping():
            raise _Stop()

    with dep.controller() as node:
        pool = ThreadPoolExecutor(max_workers=max(1, opts.workers))
        log: LearningLog | None = None
        try:
            ctx.bar.stage(method, f"run {run}: starting processes")
            dep.start()
            try:
                dep.wait_ready(node, on_progress=ready_progress)
            except RuntimeError as exc:
                why = _last_words(dep)
                more = f"\n{why}" if why else ""
                raise RuntimeError(f"{method} run {run}: {exc}{more}") from exc

            log = LearningLog(node)
            learning_log = log
            start = _library_version(node)
            first = next(
                (x for x in ctx.libraries
                 if x.get("method") == method and x.get("run") == run and x.get("epoch") == -1),
                None,
            )  # fmt: skip
            if first is None:
                first = {"method": method, "run": run, "epoch": -1, **start, "new": []}
                _log_library(ctx.out, ctx.libraries, first)
            # APIs learned in this (method, run), counted from its first start.
            seeded = set(first.get("apis", []))

            def one(task: BenchTask, epoch: int) -> None:
                nonlocal ran
                if halt.is_set():
                    return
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
                except (NoPeer, PeerLost) as exc:
                    if halt.is_set():
                        return  # the deployment is being stopped
                    # The supervisor is gone: scoring this and every later episode as a
                    # failure would say nothing about the method.
                    broken.append(f"the supervisor is gone: {exc}")
                    halt.set()
                    return
                except TriplebusError:
                    res = None  # no answer within the episode's time: a failure of its own
                wall = time.monotonic() - t0
                if halt.is_set() or ctx.stopping():
                    return  # in flight when the run stopped: it runs again on resume
                dead = _dead(dep)
                if dead:
                    broken.append(f"process(es) of the deployment exited: {dead}")
                    halt.set()
                    return
                learning = None
                if res is not None:
                    learning = learning_log.take(
                        res.header.episode_id, "summarize" in res.stage_latency_s
                    )
                row = score_row(
                    task, res, method=method, run=run, epoch=epoch, suite=suite,
                    metric=opts.metric, wall_s=wall, learning=learning,
                )  # fmt: skip
                row.session = ctx.session
                ctx.write(row)
                ran += 1
                if ctx.on_row is not None:
                    ctx.on_row(row)

            logged = {
                int(x["epoch"])
                for x in ctx.libraries
                if x.get("method") == method and x.get("run") == run
            }
            for epoch in range(opts.epochs + 1):
                pending = [t for e, t in todo if e == epoch]
                if pending:
                    ctx.bar.stage(method, f"run {run} epoch {epoch}: {len(pending)} episodes")
                    futures = [pool.submit(one, t, epoch) for t in pending]
                    inflight += futures
                    left = set(futures)
                    while left:
                        finished, left = wait(left, timeout=0.2, return_when=FIRST_COMPLETED)
                        for f in finished:
                            f.result()  # an exception of `one` (or of on_row) stops the run
                        if ctx.stopping():
                            raise _Stop()
                        if broken:
                            why = _last_words(dep)
                            raise RuntimeError(
                                f"{method} run {run}: {broken[0]}; see {dep.log_dir}. The "
                                f"finished episodes are saved: fix the cause and resume with "
                                f"`triplebus bench ldip --resume {ctx.out}`"
                                + (f"\n{why}" if why else "")
                            )
                if pending or epoch not in logged:
                    lib = {"method": method, "run": run, "epoch": epoch,
                           **_library_version(node)}  # fmt: skip
                    lib["new"] = [a for a in lib.get("apis", []) if a not in seeded]
                    _log_library(ctx.out, ctx.libraries, lib)
            complete = True
        except BaseException:
            halt.set()
            for f in inflight:
                f.cancel()
            raise
        finally:
            ctx.bar.stage(method, f"run {run}: stopping processes")
            halt.set()
            if log is not None:
                log.close()
            dep.stop()
            pool.shutdown(wait=True, cancel_futures=True)
            _append_jsonl(
                ctx.out / "deployments.jsonl",
                {"method": method, "run": run, "session": ctx.session, "episodes": ran,
                 "wall_s": time.monotonic() - t_dep, "complete": complete},
            )  # fmt: skip


def run_bench(
    opts: BenchOptions,
    *,
    console: Any = None,
    progress: bool = True,
    on_row: Callable[[Row], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> dict[str, Any]:
    """Run (or resume) a benchmark and write results.jsonl / results.json / report.md.

    Args:
        should_stop: polled while waiting; True stops the run (what SIGINT/SIGTERM set).
        on_row: called with every row once it is saved (an exception stops the run).

    Returns:
        The figures written to `results.json`.

    Raises:
        ValueError: an unknown method, library mode or `--set`, a bad subset request.
        ResumeMismatch: `opts.out` holds a run with other options.
        BenchInterrupted: `should_stop` (or KeyboardInterrupt) ended the run early; what
            finished is saved and reported.
        RuntimeError: the processes did not come up, or a process of a deployment exited
            (names them and their logs).
    """
    from rich.console import Console
    from triplebus.agents.supervisor import METHODS

    console = console or Console(stderr=True)
    stop = should_stop or (lambda: False)
    unknown = [m for m in opts.methods if m not in METHODS]
    if unknown:
        raise ValueError(f"unknown method(s) {unknown}; known: {sorted(METHODS)}")
    library_sets(opts.library_mode)  # validates the mode
    role_sets(opts.sets)  # validates the overrides
    _backend_sets(opts.backends)
    out = Path(opts.out)
    out.mkdir(parents=True, exist_ok=True)
    opts, subset, resumed = _prepare(opts, out)
    t_start = time.monotonic()
    if progress:
        what = subset.get("how") or f"{len(opts.indices)} tasks"
        console.print(
            f"{'resuming' if resumed else 'run'} {out}: {what}; task indices "
            f"{', '.join(map(str, opts.indices))}",
            highlight=False,
        )

    def reground_progress(_done: int, _total: int) -> None:
        if stop():
            raise _Stop()

    try:
        with console.status("re-grounding goals in our simulator (cached per file hash)…"):
            suite = load_suite(
                opts.file,
                cache_dir=out,
                workers=max(1, min(opts.workers, 4)),
                only=opts.indices,
                on_progress=reground_progress,
            )
    except _Stop:
        raise BenchInterrupted({"episodes": 0, "options": asdict(opts)}) from None
    reground_s = time.monotonic() - t_start
    tasks = [suite.tasks[i] for i in opts.indices]
    jsonl = out / "results.jsonl"
    rows = read_rows(jsonl)
    _repair_jsonl(jsonl, rows)
    done = {r.key() for r in rows}
    keys = {t.index for t in tasks}
    libraries: list[dict[str, Any]] = _read_jsonl(out / "library.jsonl")
    per_method = len(tasks) * opts.runs * (opts.epochs + 1)
    totals = {m: per_method for m in opts.methods}
    prior = [r for r in rows if r.index in keys and r.method in opts.methods]
    session = datetime.now().isoformat(timespec="seconds")
    _append_jsonl(
        out / "sessions.jsonl",
        {"session": session, "resumed": resumed, "workers": opts.workers,
         "done_before": len(prior), "code": code_version()},
    )  # fmt: skip

    from triplebus.bench.progress import Progress

    def figures_now(interrupted: bool) -> dict[str, Any]:
        return _write_figures(
            opts, out, suite, tasks, rows, libraries, subset,
            reground_s=reground_s, t_start=t_start, interrupted=interrupted,
            planned=per_method * len(opts.methods),
        )  # fmt: skip

    try:
        with Progress(console, totals, prior, progress) as bar, jsonl.open("ab") as sink:
            ctx = _Run(opts, out, suite, tasks, rows, libraries, sink, bar, stop, on_row, session)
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
                    if stop():
                        raise _Stop()
                    _run_deployment(ctx, method, run, todo)
                    figures_now(interrupted=False)  # a long run has a report after each
    except (_Stop, KeyboardInterrupt):
        raise BenchInterrupted(figures_now(interrupted=True)) from None
    except BaseException:
        try:
            figures_now(interrupted=True)  # what finished is reported before the error
        except Exception as exc:  # the original error is the one to raise
            console.print(f"[red]could not write the report: {exc}[/]")
        raise
    return figures_now(interrupted=False)


def analyse(rows: list[Row], libraries: list[dict[str, Any]]) -> dict[str, Any]:
    """The figures of a run's rows: SR / Err / ESR per method, level, family and epoch
    (`summary_table`), stage costs, failures by stage, what the library learned. JSON-able."""
    from triplebus.bench.costs import stage_costs
    from triplebus.bench.failures import failure_breakdown, learning_gaps
    from triplebus.bench.learning import epoch_learning

    figures = summary_table(rows)
    figures["costs"] = stage_costs(rows)
    figures["failures"] = failure_breakdown(rows)
    figures["learning"] = epoch_learning(rows, libraries)
    figures["learning_gaps"] = learning_gaps(rows)
    return figures


def _write_figures(
    opts: BenchOptions,
    out: Path,
    suite: Suite,
    tasks: list[BenchTask],
    rows: list[Row],
    libraries: list[dict[str, Any]],
    subset: dict[str, Any],
    *,
    reground_s: float,
    t_start: float,
    interrupted: bool,
    planned: int,
) -> dict[str, Any]:
    from triplebus.bench.report import write_report

    keys = {t.index for t in tasks}
    selected = [r for r in rows if r.index in keys and r.method in opts.methods]
    figures = analyse(selected, libraries)
    by_level: dict[str, list[int]] = {}
    for t in tasks:
        by_level.setdefault(str(t.level), []).append(t.index)
    deployments = _read_jsonl(out / "deployments.jsonl")
    walls: dict[str, float] = {}
    for d in deployments:
        k = f"{d.get('method')}/run{d.get('run')}"
        walls[k] = walls.get(k, 0.0) + float(d.get("wall_s", 0.0))
    figures.update(
        {
            "file": str(Path(opts.file).resolve()),
            "digest": suite.digest,
            "scene": suite.scene,
            "tasks": len(tasks),
            "episodes": len(selected),
            "planned_episodes": planned,
            "complete": len({r.key() for r in selected}) >= planned,
            "interrupted": interrupted,
            "options": asdict(opts),
            "subset": {
                "how": subset.get("how", ""),
                "per_level": opts.per_level,
                "seed": opts.seed,
                "indices": list(opts.indices),
                "by_level": dict(sorted(by_level.items(), key=lambda kv: int(kv[0]))),
            },
            "reground_fidelity": suite.fidelity,
            "reground_failures": [t.index for t in tasks if t.goal is None],
            "wall_time_s": time.monotonic() - t_start,
            "reground_wall_s": reground_s,
            "deployment_wall_s": walls,
            "sessions": _read_jsonl(out / "sessions.jsonl"),
            "library": libraries,
            "mcap": sorted(str(p.relative_to(out)) for p in out.glob("*/run*/*.mcap")),
        }
    )
    if selected:
        figures["headline"] = msgspec.to_builtins(
            summarize([r for r in selected if r.epoch == max(x.epoch for x in selected)])
        )
    tmp = out / "results.json.tmp"
    tmp.write_text(json.dumps(figures, indent=1), encoding="utf-8")
    tmp.replace(out / "results.json")
    write_report(out, figures, selected)
    return figures


def code_version() -> dict[str, Any]:
    """Which code this bench session runs: the installed `triplebus-bench` version and, from a
    git checkout, its commit and whether any file differs from it (ignored ones aside).

    A resumed run can span several commits (prompts or the client may change between its
    sessions); every session records this, and each row its session, so a figure is never
    read as one version's when it is not. No git, or not a checkout: the version only.
    """
    try:
        info: dict[str, Any] = {"version": importlib.metadata.version("triplebus-bench")}
    except importlib.metadata.PackageNotFoundError:  # run from a source tree, not installed
        info = {"version": ""}
    here = str(Path(__file__).resolve().parent)

    def git(*args: str) -> str:
        done = subprocess.run(
            ["git", "-C", here, *args], capture_output=True, text=True, timeout=30, check=True
        )
        return done.stdout.strip()

    try:
        info["commit"] = git("rev-parse", "HEAD")
        # untracked files count (a new prompt template not yet committed changes behaviour);
        # ignored ones (runs/, data/) do not
        info["dirty"] = bool(git("status", "--porcelain"))
    except (OSError, subprocess.SubprocessError):
        pass
    return info


def _append_jsonl(path: Path, obj: dict[str, Any]) -> None:
    with path.open("a", encoding="utf-8") as f:
        f.write(json.dumps(obj) + "\n")
        f.flush()
        os.fsync(f.fileno())


def _log_library(out: Path, libraries: list[dict[str, Any]], lib: dict[str, Any]) -> None:
    libraries.append(lib)
    _append_jsonl(out / "library.jsonl", lib)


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
