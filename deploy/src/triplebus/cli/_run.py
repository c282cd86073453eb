"""`triplebus demo`, `up`, `submit`, `swap`, `drain`: running the pipeline."""

from __future__ import annotations

import argparse
import sys
import threading
import time
from datetime import datetime
from pathlib import Path
from typing import Any

import msgspec
from triplebus.cli._bus import client_node
from triplebus.runtime import TriplebusError, load_config, stop_on_signals
from triplebus.runtime.cliopts import add_bus_options
from triplebus.runtime.deployment import (
    Deployment,
    DeploymentConfig,
    ProcSpec,
    free_hub,
    model_overrides,
    submit,
)
from triplebus.schemas import (
    Drain,
    EpisodeResult,
    ModelConfig,
    RoleConfig,
    RoleConfigAck,
    topics,
)

__all__ = ["DEMO_INSTRUCTIONS", "print_episode", "register", "register_bench"]

# Written for this project in the style of LDIP's observable set: implicit colour and mug
# references, relative moves, and a second stacking task that can reuse a learned skill.
DEMO_INSTRUCTIONS = [
    "Close the gripper.",
    "Stack the banana-colored block on the night-colored mug.",
    "Move the gripper 15 cm to your left.",
    "Put the sky colored block on top of the grass colored block.",
    "Place the apple colored block 10 cm to the right of the circle block.",
    "Fly the robot to the moon.",
]

LLM_ROLES = ("simplifier", "solver", "summarizer")


def print_episode(res: EpisodeResult, console: Any) -> None:
    """One episode as a person reads it: outcome, tasks, code, per-stage latency."""
    from rich.panel import Panel
    from rich.syntax import Syntax
    from rich.table import Table

    colour = {"success": "green", "executed": "green", "cannot": "yellow"}.get(res.outcome, "red")
    title = f"[{colour}]{res.outcome}[/] — {res.instruction}"
    body = Table.grid(padding=(0, 1))
    body.add_row("tasks", "; ".join(res.tasks) or "—")
    if res.score is not None:
        body.add_row("error", f"{res.score:.4f} (L1)  {res.score_l2 or 0:.4f} (L2)")
    body.add_row("attempts", str(res.attempts))
    if res.error:
        body.add_row("why", res.error)
    if res.learned:
        body.add_row("learned", ", ".join(res.learned) + f" (library v{res.library_version})")
    body.add_row("models", ", ".join(f"{k}={v}" for k, v in res.models.items()) or "—")
    lat = "  ".join(f"{k} {v * 1000:.0f} ms" for k, v in res.stage_latency_s.items())
    body.add_row("latency", lat + f"  (LLM {res.llm_latency_s * 1000:.0f} ms)")
    console.print(Panel(body, title=title, title_align="left"))
    if res.code:
        console.print(Syntax(res.code, "python", theme="ansi_dark", line_numbers=True))


def _backend_sets(args: argparse.Namespace) -> dict[str, list[str]]:
    sets: dict[str, list[str]] = {}
    for spec in getattr(args, "backend", None) or []:
        role, sep, backend = spec.partition("=")
        roles = LLM_ROLES if not sep else (role,)
        backend = backend if sep else spec
        for r in roles:
            sets.setdefault(r, []).extend(model_overrides(backend))
    return sets


_TOPOLOGY_TEXT = {
    "peers": "peers on loopback",
    "recording-router": "clients of the recording router on loopback",
}


def _demo(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    console = Console()
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    run_dir = Path(args.out or f"runs/demo-{stamp}")
    procs = [
        ProcSpec(role=r, count=args.workers if r == "sim" else 1)
        for r in ("recorder", "sim", "library", "simplifier", "solver", "summarizer", "supervisor")
    ]
    cfg = DeploymentConfig(
        ns="demo", hub=free_hub(), run_dir=str(run_dir), processes=procs, topology=args.topology
    )
    sets = _backend_sets(args)
    backend = (
        ", ".join(f"{r}={' '.join(s)}" for r, s in sets.items()) or "rules (offline, no model)"
    )
    console.print(
        f"[bold]triplebus demo[/] — {_TOPOLOGY_TEXT[cfg.topology]} ({cfg.hub}), pybullet "
        f"headless, LLM backend: {backend}"
    )
    instructions = args.instruction or DEMO_INSTRUCTIONS
    dep = Deployment(cfg, sets)
    results: list[EpisodeResult] = []
    with dep.controller() as node:
        dep.start()
        try:
            with Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                console=console,
                transient=True,
            ) as bar:
                up = bar.add_task("starting processes", total=sum(dep.expected().values()))
                dep.wait_ready(node, on_progress=lambda n, t: bar.update(up, completed=n, total=t))
            with Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                console=console,
            ) as bar:
                job = bar.add_task("episodes", total=len(instructions))
                for i, text in enumerate(instructions):
                    bar.update(job, description=f"episode {i + 1}: {text[:48]}")
                    try:
                        res = submit(node, text, task_id=f"demo-{i + 1}", timeout=args.timeout)
                    except TriplebusError as exc:
                        console.print(f"[red]episode {i + 1} failed on the bus:[/] {exc}")
                        continue
                    results.append(res)
                    bar.console.print()
                    print_episode(res, bar.console)
                    bar.advance(job)
        finally:
            dep.stop()
    _summary(results, console)
    mcaps = sorted(run_dir.glob("*.mcap"))
    console.print(f"MCAP log: {', '.join(str(p) for p in mcaps) or '(recorder wrote none)'}")
    console.print(f"process logs: {dep.log_dir}")
    stray = dep.alive()
    if stray:
        console.print(f"[red]stray processes: {stray}[/]")
        return 1
    return 0 if len(results) == len(instructions) else 1


def _summary(results: list[EpisodeResult], console: Any) -> None:
    from rich.table import Table

    table = Table(title="episodes")
    for col in ("#", "outcome", "attempts", "learned", "total ms", "non-LLM ms"):
        table.add_column(col, justify="right")
    for i, r in enumerate(results, 1):
        total = r.stage_latency_s.get("total", 0.0)
        table.add_row(
            str(i),
            r.outcome,
            str(r.attempts),
            ", ".join(r.learned) or "—",
            f"{total * 1000:.0f}",
            f"{(total - r.llm_latency_s) * 1000:.0f}",
        )
    console.print(table)


def _up(args: argparse.Namespace) -> int:
    cfg = load_config(DeploymentConfig, args.config)
    dep = Deployment(cfg, _backend_sets(args), host=args.host or "")
    stop = stop_on_signals()
    with dep.controller() as node:
        dep.start()
        try:
            dep.wait_ready(node)
            where = (
                f"host {args.host} via {', '.join(cfg.hosts[args.host].connect)}"
                if cfg.hosts
                else cfg.hub
            )
            print(
                f"triplebus up: {dep.expected()} on {where} (ns {cfg.ns}); logs in {dep.log_dir}",
                flush=True,
            )
            left: set[str] = set()
            while not stop.wait(1.0):
                exited = {n: p.returncode for n, p, _ in dep.procs if p.poll() is not None}
                # Status 0 is a clean leave (`triplebus drain` finished the instance's work):
                # the rest keep serving. Anything else is a crash and stops the deployment.
                for name in sorted(set(exited) - left):
                    if exited[name] == 0:
                        print(f"triplebus up: {name} left cleanly (drained)", flush=True)
                        left.add(name)
                crashed = {n: c for n, c in exited.items() if c != 0}
                if crashed:
                    print(
                        f"triplebus up: process(es) exited with an error: {crashed}; stopping",
                        file=sys.stderr,
                    )
                    return 1
        finally:
            dep.stop()
    return 0


def _submit(args: argparse.Namespace) -> int:
    from rich.console import Console

    with client_node(args) as node:
        res = submit(
            node,
            args.instruction,
            timeout=args.timeout,
            scene=args.scene,
            perception=args.perception,
        )
    if args.json:
        print(msgspec.json.encode(res).decode())
    else:
        print_episode(res, Console())
    return 0 if res.outcome in ("success", "executed", "cannot") else 1


def _swap(args: argparse.Namespace) -> int:
    if not args.model and not args.service:
        print("swap needs --model (and --base-url), or --service", file=sys.stderr)
        return 2
    model = ModelConfig(
        backend="openai" if args.service else args.backend,
        model=args.model or "",
        base_url=args.base_url or "",
        temperature=args.temperature,
        max_tokens=args.max_tokens,
        # A model service is a llama.cpp server: constrained JSON in its form.
        json_schema=bool(args.service) or args.json_schema,
        json_format="json_object" if args.service else args.json_format,
        service=args.service,
    )
    with client_node(args) as node:
        targets = [args.instance] if args.instance else node.wait_for_peers(args.role, 1, args.wait)
        if not targets:
            print(f"no live {args.role} instance to swap", file=sys.stderr)
            return 1
        acks: dict[str, RoleConfigAck] = {}
        done = threading.Event()

        swap = RoleConfig(
            header=node.header(), role=args.role, instance=args.instance or "", model=model
        )

        def on_ack(ack: RoleConfigAck) -> None:
            if ack.header.parent_id != swap.header.msg_id:
                return  # another swap's acknowledgement
            acks[ack.instance] = ack
            if all(t in acks for t in targets):
                done.set()

        node.subscribe(
            topics.Topic(f"triplebus/{node.ns}/control/{args.role}/*/ack", RoleConfigAck), on_ack
        )
        # The same message again until every target has acknowledged it: the ack subscription
        # may reach the router after the first copy. A role answers a copy with the ack it
        # already sent and swaps once.
        deadline = time.monotonic() + args.wait
        while not done.is_set() and time.monotonic() < deadline:
            node.publish(topics.control(node.ns, args.role), swap)
            done.wait(min(0.5, max(0.0, deadline - time.monotonic())))
    for t in targets:
        ack = acks.get(t)
        if ack is None:
            print(f"{args.role}/{t}: no acknowledgement within {args.wait} s", file=sys.stderr)
        elif ack.error:
            print(
                f"{args.role}/{t}: swap refused, keeps {ack.current.backend}:"
                f"{ack.current.model}: {ack.error}",
                file=sys.stderr,
            )
        else:
            print(
                f"{args.role}/{t}: {ack.previous.backend}:{ack.previous.model} -> "
                f"{ack.current.backend}:{ack.current.model} "
                f"({ack.in_flight_on_previous} request(s) finishing on the old model)"
            )
    return 0 if all(t in acks and not acks[t].error for t in targets) else 1


def _drain(args: argparse.Namespace) -> int:
    with client_node(args) as node:
        seen_by = time.monotonic() + min(args.wait, 10.0)
        while args.instance not in node.peers(args.role) and time.monotonic() < seen_by:
            time.sleep(0.05)
        if args.instance not in node.peers(args.role):
            print(f"{args.role}/{args.instance}: no such live instance", file=sys.stderr)
            return 1
        drain = Drain(header=node.header(), role=args.role, instance=args.instance)
        deadline = time.monotonic() + args.wait
        sent = 0.0
        # Sent again every half second until the instance has left: the first copy may go
        # out before this command's session is known to the router; a role drains once.
        while args.instance in node.peers(args.role) and time.monotonic() < deadline:
            if time.monotonic() - sent >= 0.5:
                node.publish(topics.control(node.ns, args.role), drain)
                sent = time.monotonic()
            time.sleep(0.05)
        gone = args.instance not in node.peers(args.role)
    print(f"{args.role}/{args.instance}: {'drained' if gone else 'still serving'}")
    return 0 if gone else 1


def register_bench(bench_sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = bench_sub.add_parser(
        "pipeline",
        help="per-stage episode latency with LLM time excluded",
        description="Per-stage latency of real episodes through all processes "
        "(rules backend; LLM time subtracted), non-LLM overhead per episode, and "
        "retrieval latency on a 1,000-demonstration library.",
    )
    p.add_argument("--episodes", type=int, default=30)
    p.add_argument("--demos", type=int, default=1000, help="library size for the retrieval figure")
    p.add_argument("--out", default="", help="run directory (default runs/bench-pipeline-<time>)")
    p.add_argument("--json", action="store_true", help="print one JSON object of the figures")

    def run(args: argparse.Namespace) -> int:
        from triplebus.cli._bench_pipeline import run_bench_pipeline

        return run_bench_pipeline(args.episodes, args.out, args.json, args.demos)

    p.set_defaults(func=run)


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "demo",
        help="run the end-to-end demo on the embedded default",
        description="Start recorder, sim, library and the four roles as separate "
        "processes (peers on loopback, pybullet headless, MCAP to a local file, the "
        "offline `rules` backend unless --backend says otherwise), run a handful of "
        "LDIP-style instructions end to end, and stop everything.",
    )
    p.add_argument("--workers", type=int, default=2, help="sim workers (default 2)")
    p.add_argument("--out", default="", help="run directory (default runs/demo-<time>)")
    p.add_argument(
        "--instruction",
        action="append",
        help="an instruction to run instead of the built-in ones (repeatable)",
    )
    p.add_argument(
        "--backend",
        action="append",
        metavar="[ROLE=]SPEC",
        help="rules | replay:FILE.mcap | openai:MODEL@URL, for all LLM roles or ROLE=SPEC",
    )
    p.add_argument("--timeout", type=float, default=180.0, help="seconds per episode")
    p.add_argument(
        "--topology",
        choices=["peers", "recording-router"],
        default="peers",
        help="peers on loopback (default), or the recorder as the Zenoh router with every "
        "other process its client",
    )
    p.set_defaults(func=_demo)

    p = sub.add_parser(
        "up",
        help="run a long-lived deployment from a TOML file",
        description="Start the processes a DeploymentConfig TOML lists and keep "
        "them running until Ctrl-C (see deploy/configs/up.toml).",
    )
    p.add_argument("config", type=Path, help="deployment TOML")
    p.add_argument("--backend", action="append", metavar="[ROLE=]SPEC", help="as for demo")
    p.add_argument(
        "--host",
        metavar="NAME",
        help="of a deployment across hosts ([hosts] in the file): start this host's processes, "
        "as clients of the router with their identities (see deploy/configs/multi-host.toml)",
    )
    p.set_defaults(func=_up)

    p = sub.add_parser(
        "submit",
        help="send one instruction and print its outcome",
        description="Submit one instruction to a running deployment.",
    )
    p.add_argument("instruction")
    add_bus_options(p)
    p.add_argument("--scene", default="observable", help="observable | partial")
    p.add_argument("--perception", action="store_true", help="use the perceived scene")
    p.add_argument("--timeout", type=float, default=180.0)
    p.add_argument("--json", action="store_true", help="print the EpisodeResult as JSON")
    p.set_defaults(func=_submit)

    p = sub.add_parser(
        "swap",
        help="change one role's model while the system runs",
        description="Hot-swap a role's model: in-flight requests finish on the old "
        "model, later ones use the new one; each instance acknowledges.",
    )
    p.add_argument("role", choices=LLM_ROLES)
    p.add_argument("--model", default="", help="the model's name at --base-url")
    p.add_argument("--backend", default="openai", choices=["openai", "rules", "replay"])
    p.add_argument("--base-url", default="")
    p.add_argument(
        "--service",
        default="",
        metavar="INSTANCE",
        help="a `triplebus-llm` model service by its instance name (e.g. llm-0): each role asks "
        "it for its endpoint and model, instead of --model and --base-url",
    )
    p.add_argument("--json-schema", action="store_true", help="ask for constrained JSON")
    p.add_argument("--json-format", default="json_schema", choices=["json_schema", "json_object"])
    p.add_argument("--temperature", type=float, default=0.0)
    p.add_argument("--max-tokens", type=int, default=1024)
    p.add_argument("--instance", default="", help="only this instance (default: all)")
    p.add_argument("--wait", type=float, default=10.0, help="seconds to wait for acknowledgements")
    add_bus_options(p)
    p.set_defaults(func=_swap)

    p = sub.add_parser(
        "drain",
        help="let one instance finish its requests and leave",
        description="Drain an instance: it takes no new requests, finishes those "
        "in flight, then exits. Start its replacement first.",
    )
    p.add_argument("role", choices=LLM_ROLES)
    p.add_argument("instance")
    p.add_argument("--wait", type=float, default=60.0)
    add_bus_options(p)
    p.set_defaults(func=_drain)
