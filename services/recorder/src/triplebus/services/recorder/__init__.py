"""triplebus recorder: MCAP capture of all bus traffic, and the tools that read it back.

    Recorder / RecorderConfig / run      record a namespace into rotating, crash-safe files
    McapLog                              the typed writer (one channel per key, verbatim bytes)
    LogReader, read_messages,            readers that also read crashed files
    read_llm_exchanges
    recover                              crashed file -> finished, indexed file
    compare_payloads                     same messages up to ids and times?

Console script: ``triplebus-recorder --config recorder.toml``; the ``triplebus record``,
``replay``, ``inspect`` and ``bench recorder`` subcommands live in `.cli`.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

from triplebus.services.recorder._config import RecorderConfig
from triplebus.services.recorder._errors import LogReadError, RecorderError, TopicTypeChanged
from triplebus.services.recorder._gaps import GapTracker, SenderGaps
from triplebus.services.recorder._log import McapLog, parse_header
from triplebus.services.recorder._meta import (
    GAPS_ATTACHMENT,
    GAPS_METADATA,
    INFO_METADATA,
    PeerEvent,
    is_meta_topic,
    liveliness_topic,
)
from triplebus.services.recorder._read import (
    DEFAULT_IGNORE,
    Comparison,
    LogReader,
    RawMessage,
    RecoverReport,
    compare_payloads,
    json_diff,
    read_llm_exchanges,
    read_messages,
    recover,
)
from triplebus.services.recorder._recorder import Recorder, RecorderStats, run

__all__ = [
    "DEFAULT_IGNORE",
    "GAPS_ATTACHMENT",
    "GAPS_METADATA",
    "INFO_METADATA",
    "Comparison",
    "GapTracker",
    "LogReadError",
    "LogReader",
    "McapLog",
    "PeerEvent",
    "RawMessage",
    "Recorder",
    "RecorderConfig",
    "RecorderError",
    "RecorderStats",
    "RecoverReport",
    "SenderGaps",
    "TopicTypeChanged",
    "compare_payloads",
    "is_meta_topic",
    "json_diff",
    "liveliness_topic",
    "load_recorder_config",
    "main",
    "parse_header",
    "read_llm_exchanges",
    "read_messages",
    "recover",
    "run",
]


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
