"""The `triplebus` command. Subcommands are contributed by the packages that implement them:
each module below exposes `register(subparsers)` (and optionally `register_bench(subparsers)`
for `triplebus bench <what>`), imported only when present so one missing package never breaks
the others.
"""

from triplebus.cli._main import build_parser, main

__all__ = ["build_parser", "main"]
