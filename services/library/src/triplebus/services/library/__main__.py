"""`python -m triplebus.services.library …`: the `triplebus library` commands on their own."""

from __future__ import annotations

import argparse
import sys

from triplebus.services.library.cli import register


def _main() -> int:
    parser = argparse.ArgumentParser(prog="python -m triplebus.services.library")
    sub = parser.add_subparsers(dest="command", required=True)
    register(sub)
    args = parser.parse_args()
    status: int = args.func(args)
    return status


if __name__ == "__main__":
    sys.exit(_main())
