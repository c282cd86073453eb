"""`triplebus bench ldip FILE.json`, `triplebus bench generate` and `triplebus bench calibrate`.

Import-light on purpose: the umbrella CLI imports this module for every command, so the
runner, the generator, matplotlib and the sim are imported inside the command functions.
"""

from __future__ import annotations

import argparse
import json
import sys
from datetime import datetime
from pathlib import Path
from typing import Any

__all__ = ["register_bench"]


def _ldip(args: argparse.Namespace) -> int:
    from rich.console import Console
    from triplebus.bench.runner import BenchOptions, run_bench

    console = Console(stderr=True)
    if args.resume:
        out = Path(args.resume)
        saved = out / "options.json"
        if not saved.is_file():
            console.print(f"[red]--resume {out}: no options.json there (not a bench run dir)[/]")
            return 2
        opts = BenchOptions.load(saved)
        opts.out = str(out)
    else:
        if not args.file:
            console.print("[red]give a task FILE.json (or --resume DIR)[/]")
            return 2
        methods = [m.strip() for m in (args.compare or args.method).split(",") if m.strip()]
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        opts = BenchOptions(
            file=str(Path(args.file).resolve()),
            out=args.out or f"runs/bench-ldip-{stamp}",
            runs=args.runs,
            workers=args.workers,
            backends=args.backend or [],
            perception=args.perception,
            limit=args.limit,
            seed=args.seed,
            methods=methods,
            epochs=args.epochs,
            library_mode=args.library_mode,
            timeout=args.timeout,
            metric=args.metric,
            embedder=args.embedder,
        )
    figures = run_bench(opts, console=console, progress=not args.no_progress)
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
    for name, m in figures.get("methods", {}).items():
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
    """Add `ldip`, `generate` and `calibrate` to `triplebus bench`."""
    p = sub.add_parser(
        "ldip",
        help="an LDIP-format task file through the full pipeline (SR / Err / ESR)",
        description="Run every task of an LDIP-format file through the full pipeline on the bus "
        "(supervisor, simplifier, library, solver, summarizer, N sim workers, recorder), score "
        "each final state against goals re-grounded by our simulator and the file's own goals, "
        "and report SR, Err and ESR overall, per family and per complexity level.",
    )
    p.add_argument("file", nargs="?", help="LDIP-format JSON (read in place)")
    p.add_argument("--runs", type=int, default=1, help="repeat the suite N times (mean ± std)")
    p.add_argument(
        "--workers",
        type=int,
        default=2,
        help="sim workers = supervisor concurrency = tasks submitted at once",
    )
    p.add_argument(
        "--backend",
        action="append",
        metavar="[ROLE=]SPEC",
        help="rules | replay:FILE.mcap | openai:MODEL@URL, for all LLM roles or ROLE=SPEC",
    )
    p.add_argument(
        "--perception", action="store_true", help="perceived scene instead of ground truth"
    )
    p.add_argument("--limit", type=int, default=None, help="only the first N tasks (after --seed)")
    p.add_argument("--seed", type=int, default=None, help="shuffle the task order with this seed")
    p.add_argument("--method", default="triple-s", help="pipeline configuration (see --compare)")
    p.add_argument(
        "--compare",
        default="",
        metavar="M1,M2,...",
        help="several methods (triple-s, no-simplifier, no-summarizer, no-feedback, "
        "cfr, fltrnn, voyager), each in its own deployment",
    )
    p.add_argument(
        "--epochs",
        type=int,
        default=0,
        help="K more passes over the suite with the library learned so far",
    )
    p.add_argument(
        "--library-mode",
        choices=["none", "append", "append-delete"],
        default="append-delete",
        help="how the library changes (default append-delete)",
    )
    p.add_argument("--timeout", type=float, default=180.0, help="seconds per episode")
    p.add_argument(
        "--metric",
        choices=["l1", "l2"],
        default="l1",
        help="error norm (l1 = the published evaluation)",
    )
    p.add_argument(
        "--embedder",
        choices=["minilm", "hash"],
        default="minilm",
        help="library embedder (hash: offline smoke tests only)",
    )
    p.add_argument("--out", default="", help="run directory (default runs/bench-ldip-<time>)")
    p.add_argument(
        "--resume",
        default="",
        metavar="DIR",
        help="continue a run directory: finished tasks are not run again",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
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
