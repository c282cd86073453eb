"""triplebus recorder: MCAP capture of all bus traffic, and the tools that read it back.

    Recorder / RecorderConfig / run      record a namespace into rotating, crash-safe files
    McapLog                              the typed writer (one channel per key, verbatim bytes)
    LogReader, read_messages             readers that also read crashed files (the LLM
                                         exchanges: `triplebus.llm.read_exchanges`)
    recover                              crashed file -> finished, indexed file
    compare_payloads                     same messages up to ids and times?

Console script: ``triplebus-recorder --config recorder.toml``; the ``triplebus record``,
``replay``, ``inspect`` and ``bench recorder`` subcommands live in `.cli`.
"""

from __future__ import annotations

from triplebus.services.recorder._config import RecorderConfig
from triplebus.services.recorder._errors import LogReadError, RecorderError, TopicTypeChanged
from triplebus.services.recorder._gaps import GapTracker, SenderGaps
from triplebus.services.recorder._log import McapLog, parse_header
from triplebus.services.recorder._main import load_recorder_config, main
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
    "read_messages",
    "recover",
    "run",
]
