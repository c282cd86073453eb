"""`triplebus sim exec|reground` and `triplebus bench sim` (or `python -m triplebus.services.sim`).

Progress goes to stderr (rich); `--json` prints exactly one JSON object on stdout.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from triplebus.services.sim._executor import Outcome

__all__ = ["build_parser", "main", "register", "register_bench"]

_DEFAULT_LDIP = Path("../shared/ldip/LDIP1_v1.json")


def register(subparsers: Any) -> None:
    """Add the `sim` subcommand group (`exec`, `reground`) to a subparsers object."""
    sim = subparsers.add_parser("sim", help="run policy code in the simulator, re-ground goals")
    _add_actions(sim.add_subparsers(dest="sim_command", required=True, metavar="ACTION"))


def _add_actions(sub: Any) -> None:
    p = sub.add_parser(
        "exec",
        help="execute policy files one after another in one sandbox, each from a reset scene",
    )
    p.add_argument(
        "files", nargs="+", type=Path, metavar="FILE", help="Python policy code using `pri`, "
        "`np`, `math`; several run in order on the same sandbox process"
    )  # fmt: skip
    p.add_argument(
        "--scene",
        default=None,
        help="observable | partial (default: detected from the object names the files quote; "
        "observable when they quote none)",
    )
    p.add_argument("--seed", type=int, default=None, help="randomized layout seed")
    p.add_argument("--timeout", type=float, default=60.0, help="wall-time budget (s) per file")
    p.add_argument(
        "--render",
        type=Path,
        default=None,
        help="write the final view as PNG (several files: OUT-1.png, OUT-2.png, ...)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_exec)

    p = sub.add_parser("reground", help="execute every reference code of an LDIP task file")
    p.add_argument("file", type=Path, help="LDIP task file (JSON), read in place")
    p.add_argument("--out", type=Path, default=None, help="write re-grounded goals here")
    p.add_argument("--workers", type=int, default=2, help="sandbox processes (default 2)")
    p.add_argument(
        "--scene",
        default=None,
        help="observable | partial (default: detected from the file's object names)",
    )
    p.add_argument(
        "--chain",
        default="auto",
        help="task indices also run after their predecessor without reset, comma-separated; "
        "'auto' = 63,66 for a 224-task observable file (LDIP1_v1), 'none' = no chaining",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_reground)


def register_bench(bench_subparsers: Any) -> None:
    """Add `sim` under `triplebus bench`."""
    p = bench_subparsers.add_parser(
        "sim", help="wall time per reference task, and the speed-up of 2 workers"
    )
    p.add_argument("--file", type=Path, default=_DEFAULT_LDIP, help="LDIP task file")
    p.add_argument("--limit", type=int, default=0, help="only the first N tasks (0 = all)")
    p.add_argument("--workers", type=int, default=2, help="parallel run's workers (default 2)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_bench)


def build_parser() -> argparse.ArgumentParser:
    """Standalone parser: `python -m triplebus.services.sim exec|reground ...` / `bench sim`."""
    parser = argparse.ArgumentParser(prog="python -m triplebus.services.sim")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_actions(sub)
    bench = sub.add_parser("bench", help="benchmarks")
    register_bench(bench.add_subparsers(dest="bench", required=True, metavar="WHAT"))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of `python -m triplebus.services.sim`."""
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


# --- helpers ---------------------------------------------------------------------------------


def _err(msg: str) -> None:
    from rich.console import Console

    Console(stderr=True).print(msg, highlight=False)


def _progress(total: int, label: str) -> Any:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    return Progress(
        f"[bold]{label}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        transient=True,
        console=_stderr_console(),
    )


def _advance(progress: Any, bar: Any) -> Any:
    def advance(run: object) -> None:
        progress.advance(bar)

    return advance


def _stderr_console() -> Any:
    from rich.console import Console

    return Console(stderr=True)


def _emit_json(obj: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(obj, default=float) + "\n")
    sys.stdout.flush()


# --- sim exec --------------------------------------------------------------------------------


def _cmd_exec(args: argparse.Namespace) -> int:
    from triplebus.services.sim._executor import Sandbox
    from triplebus.services.sim.reground import detect_scene, strip_fence

    codes = []
    for path in args.files:
        try:
            codes.append(strip_fence(path.read_text(encoding="utf-8")))
        except OSError as exc:
            _err(f"[red]cannot read {path}: {exc}")
            return 2
    scene = args.scene or detect_scene([{"code": c} for c in codes])
    programs = []
    with Sandbox() as box:
        for i, (path, code) in enumerate(zip(args.files, codes, strict=True), start=1):
            # reset=True (the default): every file starts from the scene's initial state, as
            # every episode of the service does.
            t0 = time.perf_counter()
            out = box.execute(code, scene=scene, layout_seed=args.seed, timeout_s=args.timeout)
            # Measured here: a program refused by the checks has no wall time of its own.
            wall = time.perf_counter() - t0
            render = _render_path(args.render, i, len(codes))
            if render is not None and out.final_state is not None:
                from PIL import Image

                rgb, _, _ = box.render()
                Image.fromarray(rgb).save(render)
            programs.append(_program_report(path, out, wall, box.pid, render))
    result: dict[str, Any] = {
        "ok": all(p["ok"] for p in programs),
        "scene": scene,
        "layout_seed": args.seed,
        "isolation": box.isolation or box.refusal,
        "programs": programs,
    }
    if args.json:
        _emit_json(result)
    else:
        _print_exec(result)
    return 0 if result["ok"] else 1


def _render_path(render: Path | None, i: int, n: int) -> Path | None:
    if render is None or n == 1:
        return render
    return render.with_name(f"{render.stem}-{i}{render.suffix or '.png'}")


def _program_report(
    path: Path, out: Outcome, wall_s: float, pid: int | None, render: Path | None
) -> dict[str, Any]:
    import msgspec
    from triplebus.services.sim.golden import state_digest

    state = out.final_state
    return {
        "file": str(path),
        "ok": out.ok,
        "error_kind": out.error_kind,
        "error_message": out.error_message,
        "error_line": out.error_line,
        "api_calls": len(out.api_calls),
        "calls": out.api_calls,
        "said": out.said,
        "printed": out.printed,
        "final_state": None if state is None else msgspec.to_builtins(state),
        # Exact floats: equal digests mean identical final states, so two runs of one program
        # (or one program after different predecessors) can be compared at a glance.
        "final_digest": state_digest(state),
        "sim_time_s": out.sim_time_s,
        "wall_time_s": wall_s,
        "worker_pid": pid,
        "render": "" if render is None or state is None else str(render),
    }


_STATE_COLUMNS = 4  # final-state columns that fit a terminal side by side


def _print_exec(r: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    con = Console()
    programs = r["programs"]
    pids = {p["worker_pid"] for p in programs}
    where = f"one sandbox (pid {next(iter(pids))})" if len(pids) == 1 else "one sandbox, restarted"
    t = Table(title=f"{len(programs)} program(s) on {where}, each from a reset {r['scene']} "
              "scene")  # fmt: skip
    t.add_column("#", justify="right")
    t.add_column("file", overflow="fold")
    t.add_column("result", no_wrap=True)
    t.add_column("line", justify="right")
    for col in ("calls", "wall s", "sim s"):
        t.add_column(col, justify="right")
    t.add_column("final state", no_wrap=True, min_width=len(programs[0]["final_digest"]) or 12)
    if len(pids) > 1:
        t.add_column("pid", justify="right")
    for i, p in enumerate(programs, start=1):
        result = "[green]ok[/]" if p["ok"] else f"[red]{p['error_kind']}[/]"
        line = str(p["error_line"]) if p["error_line"] else ""
        wall, sim = f"{p['wall_time_s']:.2f}", f"{p['sim_time_s']:.2f}"
        row = [str(i), escape(p["file"]), result, line, str(p["api_calls"]), wall, sim,
               p["final_digest"] or "-"]  # fmt: skip
        t.add_row(*row, *([str(p["worker_pid"])] if len(pids) > 1 else []))
    con.print(t)
    con.print(f"isolation: {escape(r['isolation'])}")
    for i, p in enumerate(programs, start=1):
        # Paths, messages and output are the programs' text, not markup.
        tag = f"[bold]{i}[/] {escape(p['file'])}"
        if not p["ok"]:
            con.print(f"{tag}: [red]{p['error_kind']}[/]: {escape(p['error_message'])}")
        if p["said"]:
            con.print(f"{tag} said: " + escape(" | ".join(p["said"])))
        if p["printed"]:
            con.print(f"{tag} printed:\n" + escape(p["printed"].rstrip()))
        if p["render"]:
            con.print(f"{tag} rendered to {escape(p['render'])}")
    states = [(i, p["final_state"]) for i, p in enumerate(programs, start=1) if p["final_state"]]
    if 0 < len(states) <= _STATE_COLUMNS:
        con.print(_state_table(states))
    elif states:
        con.print(f"final positions of more than {_STATE_COLUMNS} programs: see --json")


def _state_table(states: list[tuple[int, dict[str, Any]]]) -> Any:
    from rich.table import Table

    t = Table(title="final state, x y z (m); flange in the robot base frame")
    t.add_column("object")
    for i, _ in states:
        t.add_column(f"#{i}", justify="right")

    def xyz(v: Sequence[float]) -> str:
        return ", ".join(f"{c:.4f}" for c in v)

    t.add_row("gripper", *(s["gripper_state"] for _, s in states))
    t.add_row("flange (base)", *(xyz(s["gripper_pos"]) for _, s in states))
    for name in states[0][1]["objects"]:
        t.add_row(name, *(xyz(s["objects"][name]["position"]) for _, s in states))
    return t


# --- sim reground ----------------------------------------------------------------------------


def _chain(arg: str, n_tasks: int, scene: str) -> list[int]:
    from triplebus.services.sim.reground import LDIP1_ARM_DEPENDENT

    if arg == "none":
        return []
    if arg == "auto":
        return list(LDIP1_ARM_DEPENDENT) if n_tasks == 224 and scene == "observable" else []
    return [int(x) for x in arg.split(",") if x.strip()]


def _cmd_reground(args: argparse.Namespace) -> int:
    from triplebus.services.sim._errors import SimError
    from triplebus.services.sim.reground import detect_scene, reground

    try:
        raw = json.loads(args.file.read_text(encoding="utf-8"))
        if not isinstance(raw, list):
            raise ValueError(f"expected a JSON list of tasks, got {type(raw).__name__}")
        scene = args.scene or detect_scene(raw)  # a goal_pos is JSON in a string
    except (OSError, ValueError) as exc:
        _err(f"[red]cannot read task file {args.file}: {exc}")
        return 2
    n = len(raw)
    chain = _chain(args.chain, n, scene)
    try:
        with _progress(n, f"re-grounding ({scene})") as progress:
            task = progress.add_task("tasks", total=n)
            report = reground(
                args.file,
                scene=scene,
                workers=args.workers,
                chain=chain,
                on_done=lambda run: progress.advance(task),
            )
    except (SimError, ValueError, KeyError) as exc:
        from rich.markup import escape

        _err(f"[red]cannot re-ground:[/] {escape(str(exc))}")
        return 2
    if args.out is not None:
        report.write_goals(args.out)
    figures = report.as_dict()
    figures["scene_detected"] = args.scene is None
    figures["out"] = str(args.out) if args.out else ""
    if args.json:
        _emit_json(figures)
    else:
        _print_reground(figures)
    return 0 if report.n_executed == report.n else 1


def _print_reground(f: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    con = Console()
    con.print(
        f"executed {f['executed']}/{f['tasks']} ({100 * f['execute_rate']:.1f} %) on the "
        f"{f['scene']} scene ({'detected' if f['scene_detected'] else 'given'}) with "
        f"{f['workers']} workers in {f['wall_time_s']:.1f} s"
    )
    for fail in f["failures"]:
        con.print(f"  [red]task {fail['index']}[/]: {fail['kind']} (line {fail['line']}): "
                  f"{fail['message']}")  # fmt: skip
    t = Table(title="fidelity: our goals vs published goals (published L1 metric)")
    for col in ("family", "n", "within 0.05", "mean L1", "median L1", "mean L2"):
        t.add_column(col, justify="right")
    rows = [("overall", f["fidelity"]), *f["fidelity_per_family"].items()]
    for name, v in rows:
        t.add_row(name, str(v["n"]), f"{100 * v['match_rate']:.1f} %", f"{v['mean_l1']:.4f}",
                  f"{v['median_l1']:.4f}", f"{v['mean_l2']:.4f}")  # fmt: skip
    con.print(t)
    for c in f["chained"]:
        reset = "-" if c["reset_l1"] is None else f"{c['reset_l1']:.4f}"
        chained = "-" if c["chained_l1"] is None else f"{c['chained_l1']:.4f}"
        con.print(f"task {c['index']} (depends on the previous arm pose): L1 from reset "
                  f"{reset}, after the previous task {chained}")  # fmt: skip
    if f["out"]:
        con.print(f"goals written to {f['out']}")


# --- bench sim -------------------------------------------------------------------------------


def _cmd_bench(args: argparse.Namespace) -> int:
    from triplebus.services.sim._bench import bench_isolation
    from triplebus.services.sim._executor import SandboxPool
    from triplebus.services.sim.golden import golden_digests, state_digest
    from triplebus.services.sim.reground import load_ldip, reground

    if not args.file.is_file():
        _err(f"[red]task file {args.file} not found; pass --file PATH")
        return 2
    tasks = load_ldip(args.file)
    path = args.file
    if args.limit:
        import tempfile

        raw = json.loads(args.file.read_text(encoding="utf-8"))[: args.limit]
        tmp = tempfile.NamedTemporaryFile("w", suffix=".json", delete=False)  # noqa: SIM115
        with tmp:
            json.dump(raw, tmp)
        path = Path(tmp.name)
        tasks = tasks[: args.limit]
    results: dict[str, Any] = {"file": str(args.file), "tasks": len(tasks)}
    try:
        for workers in (1, args.workers):
            pool = SandboxPool(workers)
            t_start = time.perf_counter()
            pool.start()
            startup = time.perf_counter() - t_start
            try:
                with _progress(len(tasks), f"{workers} worker(s)") as progress:
                    bar = progress.add_task("tasks", total=len(tasks))
                    report = reground(path, pool=pool, on_done=_advance(progress, bar))
            finally:
                pool.close()
            walls = [r.outcome.wall_time_s for r in report.runs]
            results[f"workers_{workers}"] = {
                "workers": workers,
                "startup_s": startup,
                "wall_time_s": report.wall_time_s,
                "tasks_per_s": len(walls) / report.wall_time_s if report.wall_time_s else 0.0,
                "task_mean_s": statistics.fmean(walls),
                "task_median_s": statistics.median(walls),
                "task_p95_s": sorted(walls)[int(0.95 * (len(walls) - 1))],
                "task_max_s": max(walls),
                "executed": report.n_executed,
                "sim_time_total_s": sum(r.outcome.sim_time_s for r in report.runs),
            }
    finally:
        if path != args.file:
            path.unlink(missing_ok=True)
    golden = golden_digests(args.file)
    if golden is not None:
        results["golden_states"] = {
            "recorded": sum(1 for r in report.runs if r.task.index in golden),
            "same": sum(
                1
                for r in report.runs
                if golden.get(r.task.index) == state_digest(r.outcome.final_state)
            ),
        }
    results["isolation"] = bench_isolation()
    one = results["workers_1"]["wall_time_s"]
    many = results[f"workers_{args.workers}"]["wall_time_s"]
    results["speedup"] = one / many if many else 0.0
    if args.json:
        _emit_json(results)
    else:
        from rich.console import Console
        from rich.table import Table

        t = Table(title=f"bench sim: {len(tasks)} reference tasks of {args.file.name}")
        for col in ("workers", "total s", "tasks/s", "mean s", "median s", "p95 s", "max s",
                    "executed"):  # fmt: skip
            t.add_column(col, justify="right")
        for key in ("workers_1", f"workers_{args.workers}"):
            v = results[key]
            t.add_row(str(v["workers"]), f"{v['wall_time_s']:.1f}", f"{v['tasks_per_s']:.2f}",
                      f"{v['task_mean_s']:.3f}", f"{v['task_median_s']:.3f}",
                      f"{v['task_p95_s']:.3f}", f"{v['task_max_s']:.3f}",
                      f"{v['executed']}/{len(tasks)}")  # fmt: skip
        con = Console()
        con.print(t)
        con.print(f"speed-up with {args.workers} workers: {results['speedup']:.2f}x")
        if "golden_states" in results:
            g = results["golden_states"]
            con.print(f"final states equal to the recorded ones: {g['same']}/{g['recorded']}")
        iso = results["isolation"]
        if "refusal" in iso:
            con.print(f"[red]isolation unavailable: {iso['refusal']}")
        else:
            con.print(
                f"isolation: {iso['isolation']}\n"
                f"  per program (empty, {iso['runs']} runs): p50 {iso['program_ms_p50']:.1f} ms,"
                f" p95 {iso['program_ms_p95']:.1f} ms (target <= 20 ms)\n"
                f"  per pri call ({iso['calls']} get_current_pose): {iso['call_ms']:.3f} ms, of"
                f" which the pipe {iso['call_overhead_ms']:.3f} ms (target <= 0.2 ms; the call"
                f" itself {iso['call_direct_ms']:.3f} ms)\n"
                f"  worker start-up (pybullet scene + sandbox): {iso['worker_startup_s']:.2f} s"
            )
    return 0
