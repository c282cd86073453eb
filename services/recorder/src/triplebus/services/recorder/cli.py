"""`triplebus record | replay | inspect` and `triplebus bench recorder`.

Each handler is `args.func(args) -> int` (0 = success).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import msgspec
from triplebus.runtime.cliopts import add_bus_options, bus_node_config

__all__ = ["register", "register_bench"]


def _fail(exc: Exception) -> int:
    print(f"error: {exc}", file=sys.stderr)
    return 1


# --- record ------------------------------------------------------------------------------


def _record(args: argparse.Namespace) -> int:
    from triplebus.runtime import ConfigError, TriplebusError
    from triplebus.services.recorder import load_recorder_config, recover, run

    if args.recover:
        src, dst = args.recover
        try:
            rep = recover(src, dst)
        except TriplebusError as exc:
            return _fail(exc)
        state = "was finished" if rep.was_complete else f"was cut off ({rep.stop_reason})"
        print(
            f"recovered {rep.messages} messages on {rep.channels} channels into {dst}; "
            f"source {state}; {rep.damaged_records} damaged record(s) skipped; "
            f"{rep.missing_seq} sequence number(s) missing"
        )
        return 0
    overrides = list(args.set)
    if args.ns:
        overrides.append(f"node.ns={args.ns}")
    if args.out:
        overrides.append(f"output_dir={args.out}")
    if args.path:
        overrides.append(f"path={args.path}")
    if args.connect:
        overrides.append(f"node.bus.connect={json.dumps(args.connect)}")
    if args.listen:
        overrides.append(f"node.bus.listen={json.dumps(args.listen)}")
    try:
        cfg = load_recorder_config(args.config, overrides)
    except ConfigError as exc:
        return _fail(exc)
    return run(cfg)


# --- replay ------------------------------------------------------------------------------


def _replay(args: argparse.Namespace) -> int:
    from triplebus.runtime import Node, TriplebusError
    from triplebus.schemas import topics
    from triplebus.services.recorder._playback import PlaybackOptions, play, select

    if args.rerun:
        return _rerun(args)
    opts = PlaybackOptions(
        rate=args.rate,
        fast=args.fast,
        include=args.include,
        exclude=args.exclude,
        start_s=args.start,
        window_s=args.window,
        loop=args.loop,
        ns=args.as_ns,
    )
    try:
        msgs = select(args.files, opts)
    except TriplebusError as exc:
        return _fail(exc)
    if not msgs:
        print("nothing to replay: no recorded bus message matches the selection")
        return 1
    ns = args.as_ns or topics.parse_key(msgs[0].topic)[0]
    span = (msgs[-1].log_ns - msgs[0].log_ns) / 1e9
    try:
        node = Node(bus_node_config(args, "cli", ns=ns))
    except TriplebusError as exc:
        return _fail(exc)
    with node:
        for role in args.wait_for:
            node.wait_for_peers(role, 1, timeout=args.peer_wait)
        total = len(msgs) * max(1, args.loop)
        timing = "fast" if args.fast else f"x{args.rate:g} ({span / args.rate:.1f} s per loop)"
        if args.no_progress:
            n = play(node.publish_raw, msgs, opts)
        else:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
            )

            with Progress(
                TextColumn("replay"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                TextColumn(timing),
            ) as bar:
                task = bar.add_task("replay", total=total)
                step = max(1, total // 500)

                def progress(i: int) -> None:
                    if i % step == 0 or i == total:
                        bar.update(task, completed=i)

                n = play(node.publish_raw, msgs, opts, on_message=progress)
    print(f"published {n} messages under triplebus/{ns}/")
    return 0


def _rerun(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.markup import escape
    from triplebus.runtime import Node, TriplebusError
    from triplebus.schemas import ModelConfig
    from triplebus.services.recorder._rerun import RerunItem, rerun

    con = Console()
    model = None
    if args.model or args.base_url:
        model = ModelConfig(
            backend=args.backend, model=args.model or "", base_url=args.base_url or ""
        )
    try:
        node = Node(bus_node_config(args, "cli", ns=args.ns))
    except TriplebusError as exc:
        return _fail(exc)

    def show(item: RerunItem) -> None:
        if args.json:
            return
        head = f"{item.request_type} {item.request_id} (episode {item.episode_id or '-'})"
        if item.error:
            con.print(f"[red]✗ {escape(head)}: {escape(item.error)}[/red]")
            return
        mark = "[green]= same[/green]" if item.same else "[yellow]≠ differs[/yellow]"
        con.print(f"{mark} {escape(head)}: recorded {item.recorded_reply}, now {item.new_reply}")
        for line in item.diff[:200]:
            color = "green" if line.startswith("+") else "red" if line.startswith("-") else ""
            con.print(f"[{color}]{escape(line)}[/{color}]" if color else f"    {escape(line)}")
        if item.exec_recorded or item.exec_new:
            con.print(f"    sim: recorded code → {escape(item.exec_recorded)}")
            con.print(f"    sim: new code      → {escape(item.exec_new)}")

    with node:
        try:
            rep = rerun(
                node,
                args.files[0],
                args.rerun,
                timeout=args.timeout,
                model=model,
                execute=args.execute,
                on_item=show,
            )
        except (TriplebusError, ValueError) as exc:
            return _fail(exc)
    if args.json:
        print(msgspec.json.encode(rep).decode())
    else:
        if rep.swapped_to:
            con.print(f"model swap to {rep.swapped_to}: acked by {rep.acked_by or 'nobody'}")
        con.print(
            f"{rep.requests} request(s) to {rep.role}: {rep.same} same, "
            f"{rep.different} different, {rep.failed} failed"
        )
    return 0 if rep.failed == 0 else 1


# --- inspect -----------------------------------------------------------------------------


def _inspect(args: argparse.Namespace) -> int:
    from triplebus.runtime import TriplebusError
    from triplebus.services.recorder._inspect import inspect_log, render_html, render_terminal

    try:
        summary = inspect_log(args.file, max_frames=args.max_frames)
    except TriplebusError as exc:
        return _fail(exc)
    if args.json:
        b = msgspec.to_builtins(summary)
        for f in b["frames"]:
            f.pop("png", None)
        print(json.dumps(b))
    else:
        render_terminal(summary)
    if args.html:
        Path(args.html).write_text(render_html(summary), encoding="utf-8")
        if not args.json:
            print(f"HTML report: {args.html}")
    return 0


# --- bench -------------------------------------------------------------------------------


def _bench(args: argparse.Namespace) -> int:
    from triplebus.services.recorder._bench import main as bench_main

    return bench_main(seconds=args.seconds, as_json=args.json, size=args.size)


def register(subparsers: Any) -> None:
    """Add `record`, `replay` and `inspect` to the `triplebus` command."""
    p = subparsers.add_parser(
        "record",
        help="record all bus traffic of a namespace to MCAP",
        description="Record every message of triplebus/<ns>/** into rotating MCAP files "
        "(flushed at least every second), or repair a file cut off by a crash.",
    )
    p.add_argument("--config", help="RecorderConfig TOML")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="A.B=V",
        help="override a config field (e.g. --set rotate_s=3600)",
    )
    p.add_argument("--ns", help="namespace to record (config: node.ns)")
    p.add_argument("--out", help="output directory (config: output_dir)")
    p.add_argument("--path", help="exact file name of the first file (config: path)")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT")
    p.add_argument(
        "--recover",
        nargs=2,
        metavar=("BROKEN.mcap", "OUT.mcap"),
        help="rewrite a crashed recording (read linearly) into a finished file",
    )
    p.set_defaults(func=_record)

    p = subparsers.add_parser(
        "replay",
        help="republish a log onto the bus, or re-run one role from it",
        description="Republish recorded traffic with its original timing (or --rate / --fast), "
        "or with --rerun ROLE send the role every request it got in the log and diff replies.",
    )
    p.add_argument("files", nargs="+", metavar="FILE.mcap")
    t = p.add_mutually_exclusive_group()
    t.add_argument("--rate", type=float, default=1.0, help="speed factor (2 = twice as fast)")
    t.add_argument("--fast", action="store_true", help="ignore timing")
    p.add_argument(
        "--include",
        action="append",
        default=[],
        metavar="PATTERN",
        help="Zenoh-style key pattern to keep, e.g. 'rpc/solver/**' (repeatable)",
    )
    p.add_argument(
        "--exclude",
        action="append",
        default=[],
        metavar="PATTERN",
        help="key pattern to drop, e.g. 'status/**' (repeatable)",
    )
    p.add_argument(
        "--start", type=float, default=0.0, metavar="S", help="skip the first S seconds of the log"
    )
    p.add_argument(
        "--window", type=float, default=None, metavar="S", help="replay only S seconds from --start"
    )
    p.add_argument("--loop", type=int, default=1, metavar="N", help="play N times")
    p.add_argument("--as-ns", help="republish under this namespace")
    p.add_argument(
        "--wait-for",
        action="append",
        default=[],
        metavar="ROLE",
        help="wait until an instance of ROLE is alive before publishing",
    )
    p.add_argument("--peer-wait", type=float, default=10.0, metavar="S")
    p.add_argument("--no-progress", action="store_true")
    r = p.add_argument_group("re-run one role (--rerun)")
    r.add_argument("--rerun", metavar="ROLE", help="re-run ROLE's recorded requests live")
    r.add_argument("--ns", default="default", help="namespace of the live bus for --rerun")
    r.add_argument("--model", help="switch ROLE to this model first (RoleConfig)")
    r.add_argument("--base-url", help="OpenAI-compatible endpoint for --model")
    r.add_argument("--backend", default="openai", choices=["openai", "rules", "replay"])
    r.add_argument("--timeout", type=float, default=120.0, help="seconds per request")
    r.add_argument(
        "--execute",
        action="store_true",
        help="also execute the recorded and the new code on the live sim, and compare (off by "
        "default: on a real robot the arm moves; needed to re-run the sim itself)",
    )
    r.add_argument("--json", action="store_true", help="print one JSON report")
    add_bus_options(p, ns=False, listen=True)
    p.set_defaults(func=_replay)

    p = subparsers.add_parser(
        "inspect",
        help="summary and per-episode timeline of a log",
        description="Channels, counts, time range, nodes, gaps, and per episode: instruction → "
        "minimal tasks → demonstrations → code → execution → retries → outcome → library.",
    )
    p.add_argument("file", metavar="FILE.mcap")
    p.add_argument("--html", metavar="OUT.html", help="also write a self-contained HTML report")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--max-frames", type=int, default=12, help="camera frames in the HTML")
    p.set_defaults(func=_inspect)


def register_bench(bench_subparsers: Any) -> None:
    """Add `recorder` to `triplebus bench`."""
    p = bench_subparsers.add_parser(
        "recorder",
        help="recorder throughput, added latency, kill -9 recovery",
        description="Publisher and recorder in separate processes over Zenoh on loopback.",
    )
    p.add_argument(
        "--seconds",
        type=float,
        default=10.0,
        help="throughput phase duration (60 for the full figure)",
    )
    p.add_argument("--size", type=int, default=256, help="payload size in bytes")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_bench)
