"""The `triplebus` command's parser, assembled from the packages that provide subcommands."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

__all__ = ["build_parser", "main"]

# Modules contributing subcommands, in help order.
_PROVIDERS = (
    "triplebus.cli._bus",
    "triplebus.cli._run",
    "triplebus.cli._security",
    "triplebus.services.sim.cli",
    "triplebus.services.library.cli",
    "triplebus.services.recorder.cli",
    "triplebus.services.perception.cli",
    "triplebus.agents.solver.cli",
    "triplebus.bench.cli",
)


def _provider_modules() -> list[object]:
    mods: list[object] = []
    for name in _PROVIDERS:
        try:
            mods.append(importlib.import_module(name))
        except ModuleNotFoundError as exc:
            # Only a provider that is not installed is skipped; a broken import inside one raises.
            if exc.name is None or not name.startswith(exc.name):
                raise
    return mods


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="triplebus",
        description="Triple-S robot policy generation as processes on Eclipse Zenoh.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    bench = sub.add_parser(
        "bench",
        help="benchmarks: each prints a table, or one JSON object with --json",
        description="Benchmarks. Each prints a readable table, or with --json one JSON object.",
    )
    bench_sub = bench.add_subparsers(dest="bench", required=True, metavar="WHAT")
    for mod in _provider_modules():
        register = getattr(mod, "register", None)
        if register is not None:
            register(sub)
        register_bench = getattr(mod, "register_bench", None)
        if register_bench is not None:
            register_bench(bench_sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `triplebus` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        parser.error(f"{args.command}: no action")
    from triplebus.runtime import TriplebusError

    try:
        code = func(args)
    except TriplebusError as exc:
        # Typed errors (no peer, bad config, a bus that cannot open) are the user's to act
        # on: one line naming what went wrong, not a traceback.
        print(f"triplebus {args.command}: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())
