"""`triplebus bench solver`: the solver's answers from a real model (see `_bench`)."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from triplebus.schemas import ModelConfig

__all__ = ["register_bench"]


def register_bench(bench_subparsers: Any) -> None:
    """Add `solver` under `triplebus bench`."""
    from triplebus.agents.solver._bench import DEFAULT_STOP

    p = bench_subparsers.add_parser(
        "solver",
        help="a real model's solver answers: code forms, repairs, refusals, cut-offs, stop "
        "sequences, context fitting",
        description="Send the first-attempt solve requests of an MCAP log to a model through "
        "the solver's prompt and parser, with and without stop sequences (or, with --context, "
        "with and without fitting the prompt to the window), and count what comes back.",
    )
    p.add_argument("log", help="an MCAP log with SolveRequests (e.g. from `bench ldip`)")
    p.add_argument("--backend", required=True, metavar="openai:MODEL@URL")
    p.add_argument("--max-tokens", type=int, default=1024, help="answer budget (default 1024)")
    p.add_argument("--timeout", type=float, default=600.0, help="seconds per call")
    p.add_argument("--limit", type=int, default=0, help="only the first N requests")
    p.add_argument(
        "--stop",
        action="append",
        default=None,
        help=f"stop sequence for the `stop` variant (repeatable; default {DEFAULT_STOP!r})",
    )
    p.add_argument(
        "--context",
        type=int,
        default=0,
        help="compare unfitted and fitted prompts for an N-token window (start the server "
        "with that n_ctx)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd)


def _cmd(args: argparse.Namespace) -> int:
    from triplebus.agents.solver._bench import DEFAULT_STOP, LogUnreadable, format_table, run_bench
    from triplebus.llm import openai_endpoint

    endpoint = openai_endpoint(args.backend)
    if endpoint is None:
        print(f"--backend {args.backend!r}: expected openai:MODEL@URL", file=sys.stderr)
        return 2
    model, url = endpoint
    cfg = ModelConfig(
        backend="openai",
        model=model,
        base_url=url,
        max_tokens=args.max_tokens,
        timeout_s=args.timeout,
        retries=0,
    )
    try:
        fig = run_bench(
            args.log,
            cfg,
            limit=args.limit,
            stop=args.stop or DEFAULT_STOP,
            context=args.context,
            progress=not args.json,
        )
    except LogUnreadable as e:
        print(f"triplebus bench solver: {e}", file=sys.stderr)
        return 2
    print(json.dumps(fig, indent=1) if args.json else format_table(fig))
    return 0
