"""Recorder-internal names: meta channels and metadata records written into MCAP files.

These are **not bus keys**. They never start with ``triplebus/`` so that no reader can mistake
them for traffic (replay skips them), and they are only ever written by the recorder itself.

    _recorder/<ns>/liveliness      PeerEvent per join/leave seen through liveliness tokens
    _recorder/<ns>/image/<sender>  foxglove.RawImage of every CameraFrame (see _foxglove.py)

Metadata records (MCAP ``Metadata``, shown by Foxglove and ``mcap info``/``mcap cat``):

    triplebus.recorder             file-level facts: ns, recorder instance, file index, times,
                                   whether the file was finished cleanly or recovered
    triplebus.recorder.gaps        per-sender sequence gap counts; ``complete`` = "true" only
                                   if no sender skipped a sequence number in this file

The same gap report is attached in full as ``gaps.json`` (``application/json``).
"""

from __future__ import annotations

from typing import Any, Final, Literal

import msgspec

__all__ = [
    "GAPS_ATTACHMENT",
    "GAPS_METADATA",
    "INFO_METADATA",
    "META_PREFIX",
    "UNKNOWN_SCHEMA",
    "UNKNOWN_SCHEMA_NAME",
    "PeerEvent",
    "is_meta_topic",
    "liveliness_topic",
    "peer_event_schema",
]

META_PREFIX: Final = "_recorder/"
INFO_METADATA: Final = "triplebus.recorder"
GAPS_METADATA: Final = "triplebus.recorder.gaps"
GAPS_ATTACHMENT: Final = "gaps.json"
UNKNOWN_SCHEMA_NAME: Final = "triplebus.Unknown"
UNKNOWN_SCHEMA: Final[dict[str, Any]] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": UNKNOWN_SCHEMA_NAME,
    "description": "a key no triplebus topic matches: payload recorded verbatim, not validated",
}


class PeerEvent(msgspec.Struct, frozen=True, kw_only=True):
    """A node joined (`alive`) or left the bus, as the recorder saw its liveliness token."""

    ns: str
    role: str
    instance: str
    alive: bool
    event: Literal["join", "leave"]
    t_ns: int


def liveliness_topic(ns: str) -> str:
    """MCAP topic (recorder-internal, not a bus key) of the liveliness events of `ns`."""
    return f"{META_PREFIX}{ns}/liveliness"


def is_meta_topic(topic: str) -> bool:
    """True for the recorder's own channels (never replayed onto a bus)."""
    return topic.startswith(META_PREFIX)


def peer_event_schema() -> dict[str, Any]:
    """JSON Schema of `PeerEvent` (draft 2020-12)."""
    schema = msgspec.json.schema(PeerEvent)
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema.setdefault("title", "triplebus.recorder.PeerEvent")
    return schema
