"""Errors of the recorder, its readers and its tools."""

from __future__ import annotations

from triplebus.runtime.errors import TriplebusError

__all__ = ["LogReadError", "RecorderError", "TopicTypeChanged"]


class RecorderError(TriplebusError):
    """Base of the recorder's errors."""


class TopicTypeChanged(RecorderError):
    """A topic already recorded with one message type was given another one."""

    def __init__(self, topic: str, registered: str, offered: str) -> None:
        super().__init__(
            f"topic {topic!r} is recorded as {registered} and cannot change to {offered} "
            "within one file: wire types evolve by adding fields, never by changing type; "
            "record the new type under its own key or start a new file"
        )
        self.topic, self.registered, self.offered = topic, registered, offered


class LogReadError(RecorderError):
    """An MCAP log could not be read (missing, not MCAP, or corrupt before any data)."""

    def __init__(self, path: str, detail: str, hint: str = "") -> None:
        super().__init__(
            f"cannot read MCAP log {path!r}: {detail}"
            + (f"; {hint}" if hint else "; check the path, or run `triplebus record --recover`")
        )
        self.path, self.detail = path, detail
