"""The `triplebus-recorder` process: its config file and its entry point."""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

from triplebus.services.recorder._config import RecorderConfig
from triplebus.services.recorder._recorder import run

__all__ = ["load_recorder_config", "main"]


def load_recorder_config(path: str | None, overrides: Sequence[str] = ()) -> RecorderConfig:
    """Load `RecorderConfig` from TOML (or defaults) with `a.b=value` overrides.

    Raises:
        ConfigError: unknown field or bad value; the message names its `$.path`.
    """
    from triplebus.runtime import load_config

    # As every service does: the role is the recorder's own unless an override says
    # otherwise, so `--set node.ns=lab` alone (no file) builds a whole node section.
    return load_config(RecorderConfig, path, ["node.role=recorder", *overrides])


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of `triplebus-recorder --config FILE.toml [--set a.b=v ...]`."""
    from triplebus.runtime import ConfigError

    p = argparse.ArgumentParser(prog="triplebus-recorder", description=__doc__.splitlines()[0])
    p.add_argument("--config", help="RecorderConfig TOML file (default: all defaults)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="A.B=V",
        help="override a config field, e.g. --set node.ns=lab",
    )
    p.add_argument("-v", "--verbose", action="store_true")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING)
    try:
        cfg = load_recorder_config(args.config, args.set)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return run(cfg)
