"""`triplebus bench ldip FILE.json`, `triplebus bench generate` and `triplebus bench calibrate`.

Import-light on purpose: the umbrella CLI imports this module for every command, so the
runner, the generator, matplotlib and the sim are imported inside the command functions.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from datetime import datetime
from pathlib import Path
from typing import Any

__all__ = ["register_bench"]


# `bench ldip` options -> BenchOptions fields, with their defaults. The parser's defaults are
# None, so that what was given can be told from what was not (a resumed run takes the saved
# options and refuses given ones that differ).
_LDIP_DEFAULTS: dict[str, Any] = {
    "runs": 1,
    "workers": 2,
    "backends": [],
    "perception": False,
    "limit": None,
    "seed": None,
    "per_level": None,
    "methods": ["triple-s"],
    "epochs": 0,
    "library_mode": "append-delete",
    "timeout": 180.0,
    "metric": "l1",
    "embedder": "minilm",
    "sets": [],
    "model_service": "",
}


def _given(args: argparse.Namespace) -> dict[str, Any]:
    """The `BenchOptions` fields given on the command line."""
    given: dict[str, Any] = {}
    if args.file:
        given["file"] = str(Path(args.file).resolve())
    plain = ("runs", "workers", "perception", "limit", "seed", "per_level", "epochs",
             "library_mode", "timeout", "metric", "embedder")  # fmt: skip
    for name in plain:
        if getattr(args, name) is not None:
            given[name] = getattr(args, name)
    if args.backend is not None:
        given["backends"] = list(args.backend)
    if args.set is not None:
        given["sets"] = list(args.set)
    if args.model_service is not None:
        given["model_service"] = str(Path(args.model_service).resolve())
    names = args.compare or args.method
    if names is not None:
        given["methods"] = [m.strip() for m in names.split(",") if m.strip()]
    return given


class _StopSignals:
    """SIGINT/SIGTERM set a flag the run polls (no exception raised inside a wait); the
    previous handlers come back on exit."""

    def __init__(self) -> None:
        self.signum = 0
        self._old: dict[int, Any] = {}

    def __call__(self, signum: int, _frame: object) -> None:
        self.signum = signum  # only an attribute: safe in a signal handler

    def __enter__(self) -> _StopSignals:
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self)
        return self

    def __exit__(self, *exc: object) -> None:
        import signal

        for sig, old in self._old.items():
            signal.signal(sig, old)

    def is_set(self) -> bool:
        return bool(self.signum)


def _ldip(args: argparse.Namespace) -> int:
    from rich.console import Console
    from triplebus.bench.runner import BenchInterrupted, BenchOptions, run_bench

    console = Console(stderr=True)
    given = _given(args)
    if args.resume:
        out = Path(args.resume)
        saved = out / "options.json"
        if not saved.is_file():
            console.print(f"[red]--resume {out}: no options.json there (not a bench run dir)[/]")
            return 2
        # The saved options, with what was given on top: the run refuses any that differ
        # (but --workers).
        opts = replace(BenchOptions.load(saved), **given, out=str(out))
    else:
        if not args.file:
            console.print("[red]give a task FILE.json (or --resume DIR)[/]")
            return 2
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        fields = {**_LDIP_DEFAULTS, **given}
        opts = BenchOptions(out=args.out or f"runs/bench-ldip-{stamp}", **fields)
    with _StopSignals() as signals:
        try:
            figures = run_bench(
                opts, console=console, progress=not args.no_progress, should_stop=signals.is_set
            )
        except BenchInterrupted as stop:
            f = stop.figures
            console.print(
                f"[yellow]stopped: {f.get('episodes', 0)} of {f.get('planned_episodes', '?')} "
                f"episodes saved in {opts.out} (episodes in flight are run again); continue "
                f"with `triplebus bench ldip --resume {opts.out}`[/]"
            )
            import signal

            return 128 + (signals.signum or signal.SIGINT)
        except ValueError as exc:  # a bad option, or a resume with other options
            from rich.markup import escape

            console.print(f"[red]{escape(str(exc))}[/]", soft_wrap=True)
            return 2
        except RuntimeError as exc:  # processes that did not come up, or exited
            from rich.markup import escape

            hint = (
                ""
                if "--resume" in str(exc)
                else f"\n(the finished episodes are saved; continue with "
                f"`triplebus bench ldip --resume {escape(opts.out)}`)"
            )
            console.print(f"[red]{escape(str(exc))}[/]{hint}", soft_wrap=True)
            return 1
    if args.json:
        print(json.dumps(_headline(figures)))
    else:
        _print_table(figures, console)
    return 0


def _headline(figures: dict[str, Any]) -> dict[str, Any]:
    """The figures without the per-task detail (one JSON object on stdout)."""
    keep = (
        "file",
        "digest",
        "scene",
        "tasks",
        "episodes",
        "methods",
        "reground_fidelity",
        "subset",
        "planned_episodes",
        "complete",
        "interrupted",
        "sessions",
        "costs",
        "learning_gaps",
        "wall_time_s",
        "reground_wall_s",
        "deployment_wall_s",
        "library",
        "mcap",
        "headline",
    )
    out = {k: figures[k] for k in keep if k in figures}
    out["out"] = figures.get("options", {}).get("out", "")
    return out


def _print_table(figures: dict[str, Any], console: Any) -> None:
    from rich.table import Table

    table = Table(title=f"LDIP bench — {Path(str(figures.get('file', ''))).name}")
    for col in ("method", "tasks", "SR", "Err", "ESR", "SR (published)"):
        table.add_column(col, justify="right")
    methods = figures.get("methods", {})
    asked = [m for m in figures.get("options", {}).get("methods", []) if m in methods]
    for name in [*asked, *(m for m in methods if m not in asked)]:
        m = methods[name]
        o, p = m["overall"], m["overall_published"]
        sd = f" ± {o['sr_std']:.1%}" if o["runs"] > 1 else ""
        table.add_row(
            name,
            str(o["tasks"]),
            f"{o['sr']:.1%}{sd}",
            f"{o['err']:.4f}",
            f"{o['esr']:.1%}",
            f"{p['sr']:.1%}" if p["tasks"] else "—",
        )
    console.print(table)
    out = figures.get("options", {}).get("out", "")
    console.print(
        f"wall time {figures.get('wall_time_s', 0):.1f} s; report: {out}/report.md; "
        f"results: {out}/results.json"
    )


def _generate(args: argparse.Namespace) -> int:
    from triplebus.bench.generate import generate_suite

    tasks = generate_suite(
        n=args.n,
        seed=args.seed,
        scene=args.scene,
        vocab=args.vocab,
        layout_seed=args.layout_seed,
        workers=args.workers,
    )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(tasks, indent=1), encoding="utf-8")
    fams: dict[str, int] = {}
    for t in tasks:
        fams[t["family"]] = fams.get(t["family"], 0) + 1
    summary = {
        "out": str(out),
        "tasks": len(tasks),
        "scene": args.scene,
        "vocab": args.vocab,
        "seed": args.seed,
        "layout_seed": args.layout_seed,
        "families": fams,
    }
    if args.json:
        print(json.dumps(summary))
    else:
        print(
            f"wrote {len(tasks)} tasks ({args.scene}, {args.vocab} vocabulary) to {out}: "
            + ", ".join(f"{k} {v}" for k, v in sorted(fams.items())),
            file=sys.stderr,
        )
    return 0


_PUBLISHED = Path("../shared/ldip/LDIP1_v1.json")


def _calibrate(args: argparse.Namespace) -> int:
    from rich.console import Console
    from triplebus.bench.calibrate import calibrate

    console = Console(stderr=True)
    path = Path(args.file)
    if not path.is_file():
        console.print(f"[red]task file {path} not found; give the LDIP file's path[/]")
        return 2
    with console.status(f"re-grounding {path.name}"):
        result = calibrate(path, workers=args.workers)
    if args.json:
        print(json.dumps(result))
    else:
        f = result["fidelity"]
        print(
            f"{path.name}: {result['tasks']} tasks ({result['kind']}), goals within the "
            f"success threshold {f['match_rate']:.1%} (mean L1 {f['mean_l1']:.4f}), "
            f"{result['wall_time_s']:.1f} s"
        )
        for c in result["checks"]:
            print(f"  {'ok  ' if c['ok'] else 'FAIL'} {c['name']}: {c['detail']}")
    return 0 if result["ok"] else 1


def register_bench(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add `ldip`, `generate`, `calibrate` and `simplifier` to `triplebus bench`."""
    p = sub.add_parser(
        "ldip",
        help="an LDIP-format task file through the full pipeline (SR / Err / ESR)",
        description="Run every task of an LDIP-format file (or a stratified subset) through the "
        "full pipeline on the bus (supervisor, simplifier, library, solver, summarizer, N sim "
        "workers, recorder), score each final state against goals re-grounded by our simulator "
        "and the file's own goals, and report SR, Err and ESR overall, per family and per "
        "complexity level, the cost of each stage, where episodes fail and what the library "
        "learned. Every finished episode is saved at once: SIGINT/SIGTERM stop the run cleanly "
        "and --resume DIR continues it.",
    )
    p.add_argument("file", nargs="?", help="LDIP-format JSON (read in place)")
    p.add_argument("--runs", type=int, help="repeat the suite N times (mean ± std; default 1)")
    p.add_argument(
        "--workers",
        type=int,
        help="sim workers = supervisor concurrency = tasks submitted at once (default 2; the "
        "one option a resumed run may change)",
    )
    p.add_argument(
        "--backend",
        action="append",
        metavar="[ROLE=]SPEC",
        help="rules | replay:FILE.mcap | openai:MODEL@URL | service:INSTANCE (the model "
        "service of --model-service), for all LLM roles or ROLE=SPEC (default rules)",
    )
    p.add_argument(
        "--model-service",
        metavar="FILE.toml",
        help="start this triplebus-llm config in every deployment (role llm; its overrides: "
        "--set llm:PATH=VALUE) and name it with --backend service:INSTANCE",
    )
    p.add_argument(
        "--set",
        action="append",
        metavar="[ROLE:]PATH=VALUE",
        help="a config override of a role of every deployment (no ROLE: simplifier, solver "
        "and summarizer), e.g. model.timeout_s=300, supervisor:timeouts.solve=600",
    )
    p.add_argument(
        "--perception",
        action="store_true",
        default=None,
        help="perceived scene instead of ground truth",
    )
    p.add_argument("--limit", type=int, help="only the first N tasks (after --seed)")
    p.add_argument(
        "--seed",
        type=int,
        help="shuffle the task order with this seed; with --per-level: which tasks are taken",
    )
    p.add_argument(
        "--per-level",
        type=int,
        metavar="N",
        help="a stratified subset: N tasks from every complexity level of the file, chosen "
        "by --seed (default 0), levels interleaved in the run order; the indices are saved "
        "in options.json and the report",
    )
    p.add_argument("--method", help="pipeline configuration (see --compare; default triple-s)")
    p.add_argument(
        "--compare",
        metavar="M1,M2,...",
        help="several methods (triple-s, no-simplifier, no-summarizer, no-feedback, "
        "cfr, fltrnn, voyager), each in its own deployment",
    )
    p.add_argument(
        "--epochs",
        type=int,
        help="K more passes over the suite with the library learned so far (default 0)",
    )
    p.add_argument(
        "--library-mode",
        choices=["none", "append", "append-delete"],
        help="how the library changes (default append-delete)",
    )
    p.add_argument("--timeout", type=float, help="seconds per episode (default 180)")
    p.add_argument(
        "--metric",
        choices=["l1", "l2"],
        help="error norm (default l1 = the published evaluation)",
    )
    p.add_argument(
        "--embedder",
        choices=["minilm", "hash"],
        help="library embedder (default minilm; hash: offline smoke tests only)",
    )
    p.add_argument(
        "--out",
        default="",
        help="run directory (default runs/bench-ldip-<time>); one that holds a run with the "
        "same options is continued",
    )
    p.add_argument(
        "--resume",
        default="",
        metavar="DIR",
        help="continue a run directory with its saved options: only missing episodes run; "
        "other options than the saved ones are refused (except --workers)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress display")
    p.add_argument("--json", action="store_true", help="print one JSON object of the figures")
    p.set_defaults(func=_ldip)

    p = sub.add_parser(
        "generate",
        help="write an LDIP-format task suite with goals grounded in our simulator",
        description="Generate tasks in every LDIP family with implicit references of every "
        "kind, reference code built from each task's meaning, and goals reached by executing "
        "that code in the simulator.",
    )
    p.add_argument("--scene", choices=["observable", "partial"], default="observable")
    p.add_argument("--n", type=int, default=60, help="number of tasks")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--layout-seed",
        type=int,
        default=None,
        help="randomized object layout (default: the published layout)",
    )
    p.add_argument(
        "--vocab",
        choices=["train", "held-out"],
        default="train",
        help="synonyms and sentence templates (the two are disjoint)",
    )
    p.add_argument("--workers", type=int, default=2, help="sandboxes grounding the goals")
    p.add_argument("--out", required=True, help="output FILE.json")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.set_defaults(func=_generate)

    p = sub.add_parser(
        "calibrate",
        help="check the simulator and classifiers against an LDIP file (the published one)",
        description="Re-ground every task of an LDIP-format file and check it: every reference "
        "program executes; for the published LDIP1_v1 file, every final state is the recorded "
        "one, the goals match the published ones at least as well as when last measured, and "
        "the family counts and complexity levels are LDIP1's; for a generated file, the goals "
        "are the simulator's own and the family classifier agrees with the generator. Exit "
        "status 1 when a check fails.",
    )
    p.add_argument(
        "file",
        nargs="?",
        default=str(_PUBLISHED),
        help=f"LDIP-format JSON, read in place (default {_PUBLISHED})",
    )
    p.add_argument("--workers", type=int, default=2, help="sandboxes re-grounding the goals")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_calibrate)

    p = sub.add_parser(
        "simplifier",
        help="the simplify stage alone: plans scored against a run's goals, recorded or asked "
        "again of a model per prompt version",
        description="Score simplifier plans against the goals of a `bench ldip` run: follow "
        "each plan's tasks on the scene the simplifier saw and check the objects it moves, "
        "where it puts them and where it leaves the gripper. Without --backend, the plans the "
        "run recorded (beside each episode's success); with --backend openai:MODEL@URL, each "
        "recorded request asked again through the simplifier's prompt, once per --versions.",
    )
    p.add_argument("run", help="a `bench ldip` run directory (options.json, MCAP logs)")
    p.add_argument("--method", default="triple-s",
                   help="whose recorded plans and requests (default triple-s)")  # fmt: skip
    p.add_argument("--backend", default=None, metavar="openai:MODEL@URL")
    p.add_argument("--versions", default="v4", help="template versions, e.g. v3,v4 (default v4)")
    p.add_argument("--json-schema", choices=("off", "json_object", "json_schema"),
                   default="json_object",
                   help="structured output: llama.cpp's json_object form (default), OpenAI's "
                   "json_schema form, or off")  # fmt: skip
    p.add_argument("--max-tokens", type=int, default=512, help="answer budget (default 512)")
    p.add_argument("--timeout", type=float, default=600.0, help="seconds per call")
    p.add_argument("--limit", type=int, default=0, help="only the first N tasks")
    p.add_argument("--plot", default=None, metavar="FILE.png", help="also plot the figures")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_simplifier)


def _simplifier(args: argparse.Namespace) -> int:
    from triplebus.bench.simplify import (
        RunUnreadable,
        format_table,
        plot,
        run_bench,
        score_recorded,
    )
    from triplebus.llm import openai_endpoint
    from triplebus.schemas import ModelConfig

    try:
        if args.backend is None:
            fig = score_recorded(args.run, args.method)
        else:
            endpoint = openai_endpoint(args.backend)
            if endpoint is None:
                print(f"--backend {args.backend!r}: expected openai:MODEL@URL", file=sys.stderr)
                return 2
            model, url = endpoint
            cfg = ModelConfig(
                backend="openai", model=model, base_url=url, max_tokens=args.max_tokens,
                timeout_s=args.timeout, retries=0, json_schema=args.json_schema != "off",
                json_format="json_schema" if args.json_schema == "json_schema" else "json_object",
            )  # fmt: skip
            versions = [v.strip() for v in args.versions.split(",") if v.strip()]
            # progress goes to stderr, so it is shown with --json too (stdout is the JSON)
            fig = run_bench(
                args.run, cfg, versions, method=args.method, limit=args.limit, progress=True
            )
    except RunUnreadable as e:
        print(f"triplebus bench simplifier: {e}", file=sys.stderr)
        return 2
    print(json.dumps(fig, indent=1) if args.json else format_table(fig))
    if args.plot:
        print(f"plot: {plot(fig, args.plot)}", file=sys.stderr)
    return 0
