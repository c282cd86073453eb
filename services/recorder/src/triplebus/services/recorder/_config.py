"""`RecorderConfig`: the recorder's one typed config (TOML, unknown fields refused)."""

from __future__ import annotations

from typing import Literal

import msgspec
from triplebus.runtime import NodeConfig

__all__ = ["RecorderConfig"]


def _recorder_node() -> NodeConfig:
    return NodeConfig(role="recorder")


class RecorderConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """How and where the recorder writes.

    Files are named ``<output_dir>/<prefix>-<UTC start time>-<index>.mcap``; with `path` set,
    the first file is exactly `path` and rotated ones get ``-<index>`` before the suffix.

    Attributes:
        node: bus identity (role is normally ``recorder``).
        output_dir: directory of the log files (created if missing).
        prefix: file name prefix.
        path: an exact file name for the first file (overrides dir/prefix naming).
        rotate_bytes: start a new file once the current one reaches this size (0: never).
        rotate_s: start a new file after this many seconds (0: never).
        chunk_bytes: uncompressed chunk size that closes a chunk early.
        flush_s: close the open chunk and flush the file at least this often; what a
            `kill -9` can lose is bounded by it (must be <= 1 s).
        compression: chunk compression.
        queue_limit: messages buffered between the bus and the writer before the bus
            subscription is slowed down (Zenoh's backpressure then reaches the publishers).
        poll_s: the subscription takes messages from Zenoh in batches at most this far
            apart instead of being woken per message (fewer wake-ups competing with the
            roles for CPU); a message's log time is when the recorder took it, so at most
            this much after it arrived (its publish time is the sender's, exact).
            0 wakes per message.
    """

    node: NodeConfig = msgspec.field(default_factory=_recorder_node)
    output_dir: str = "logs"
    prefix: str = "triplebus"
    path: str = ""
    rotate_bytes: int = 512 * 1024 * 1024
    rotate_s: float = 0.0
    chunk_bytes: int = 1024 * 1024
    flush_s: float = 0.5
    compression: Literal["zstd", "none"] = "zstd"
    queue_limit: int = 20000
    poll_s: float = 0.002

    def __post_init__(self) -> None:
        if not 0 < self.flush_s <= 1.0:
            raise ValueError(f"flush_s must be in (0, 1] seconds, got {self.flush_s}")
        if not 0 <= self.poll_s <= 0.1:
            raise ValueError(f"poll_s must be in [0, 0.1] seconds, got {self.poll_s}")
        if self.rotate_bytes < 0 or self.rotate_s < 0 or self.chunk_bytes <= 0:
            raise ValueError("rotate_bytes, rotate_s must be >= 0 and chunk_bytes > 0")
