"""Reading triplebus MCAP logs: tolerant linear reader, typed message readers, recovery,
and payload comparison for deterministic replay checks.

Every reader here reads the file front to back and stops cleanly at a cut-off tail, so the
same code reads finished files and files of a recorder killed with `kill -9`.
"""

from __future__ import annotations

import io
import struct
from collections.abc import Collection, Iterable, Iterator
from pathlib import Path
from typing import Any, NamedTuple

import msgspec
import zstandard
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, DataEnd, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from triplebus.runtime import key_matches
from triplebus.schemas import Message as WireMessage
from triplebus.schemas import topics
from triplebus.services.recorder._errors import LogReadError
from triplebus.services.recorder._log import McapLog, parse_header
from triplebus.services.recorder._meta import (
    GAPS_ATTACHMENT,
    GAPS_METADATA,
    INFO_METADATA,
    UNKNOWN_SCHEMA,
    UNKNOWN_SCHEMA_NAME,
    is_meta_topic,
)

__all__ = [
    "DEFAULT_IGNORE",
    "Comparison",
    "LogReader",
    "RawMessage",
    "RecoverReport",
    "compare_payloads",
    "json_diff",
    "read_messages",
    "recover",
]

_MAGIC = b"\x89MCAP0\r\n"
_BAD_RECORD = (McapError, struct.error, ValueError, zstandard.ZstdError, UnicodeDecodeError)


class RawMessage(NamedTuple):
    """One recorded message as stored: topic, times, sequence, schema name and bytes."""

    topic: str
    schema_name: str
    log_ns: int
    publish_ns: int
    seq: int
    data: bytes
    channel_id: int


class LogReader:
    """Front-to-back reader of one MCAP file that tolerates a truncated tail.

    After iterating, `complete` says whether the footer was reached; `stopped_at` and
    `stop_reason` say where and why reading stopped otherwise. `metadata` and `attachments`
    hold what was seen in the data section.

    Args:
        path: the MCAP file.

    Raises:
        LogReadError: the file is missing or does not start with the MCAP magic.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            self._size = self.path.stat().st_size
            with self.path.open("rb") as f:
                magic = f.read(8)
        except OSError as exc:
            raise LogReadError(str(self.path), f"{type(exc).__name__}: {exc}") from exc
        if magic != _MAGIC:
            raise LogReadError(str(self.path), f"not an MCAP file (starts with {magic!r})")
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.metadata: list[tuple[str, dict[str, str]]] = []
        self.attachments: list[Attachment] = []
        self.complete = False
        self.stopped_at = 0
        self.stop_reason = ""
        self.bad_chunks = 0

    def _one(self, head: bytes, body: bytes) -> Any:
        rd = StreamReader(io.BytesIO(head + body), skip_magic=True, emit_chunks=True)
        return next(iter(rd.records), None)

    def records(self) -> Iterator[Schema | Channel | Message | Metadata | Attachment]:
        """Schemas, channels, messages, metadata and attachments in file order."""
        with self.path.open("rb") as f:
            f.read(8)
            data_ended = False
            while True:
                pos = f.tell()
                head = f.read(9)
                if len(head) < 9:
                    self.stopped_at = pos
                    self.stop_reason = "end of file" if not head else "cut inside a record header"
                    return
                opcode, length = struct.unpack("<BQ", head)
                if opcode == Opcode.FOOTER:
                    self.complete = True
                    self.stopped_at = pos
                    self.stop_reason = "footer"
                    return
                if pos + 9 + length > self._size:
                    self.stopped_at = pos
                    self.stop_reason = f"record (opcode {opcode:#x}) cut off by end of file"
                    return
                body = f.read(length)
                if data_ended:
                    continue  # summary section: repeats what the data section held
                try:
                    rec = self._one(head, body)
                    if isinstance(rec, Chunk):
                        inner = breakup_chunk(rec, validate_crc=True)
                    else:
                        inner = [rec]
                except _BAD_RECORD as exc:
                    # A damaged record (only ever seen at a crashed tail): skip it, keep going.
                    self.bad_chunks += 1
                    self.stop_reason = f"skipped damaged record at {pos}: {exc}"
                    continue
                for r in inner:
                    if isinstance(r, Schema):
                        self.schemas[r.id] = r
                    elif isinstance(r, Channel):
                        self.channels[r.id] = r
                    elif isinstance(r, Metadata):
                        self.metadata.append((r.name, dict(r.metadata)))
                    elif isinstance(r, Attachment):
                        self.attachments.append(r)
                    elif isinstance(r, DataEnd):
                        data_ended = True
                        continue
                    elif not isinstance(r, Message):
                        continue
                    yield r

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
        """Recorded messages in file order, optionally only on topics matching `topics`
        (exact topics or Zenoh-style `*`/`**` patterns)."""
        pats = list(topics) if topics is not None else None
        keep: dict[int, bool] = {}
        for r in self.records():
            if not isinstance(r, Message):
                continue
            ch = self.channels.get(r.channel_id)
            if ch is None:
                continue  # a message whose channel record was lost with a damaged chunk
            ok = keep.get(r.channel_id)
            if ok is None:
                ok = pats is None or any(p == ch.topic or key_matches(p, ch.topic) for p in pats)
                keep[r.channel_id] = ok
            if not ok:
                continue
            sc = self.schemas.get(ch.schema_id)
            yield RawMessage(
                ch.topic,
                sc.name if sc else "",
                r.log_time,
                r.publish_time,
                r.sequence,
                r.data,
                r.channel_id,
            )

    def meta(self, name: str) -> dict[str, str] | None:
        """The last metadata record called `name` (after iterating), or None."""
        for n, d in reversed(self.metadata):
            if n == name:
                return d
        return None


_decoders: dict[str, Any] = {}


def _decoder(key: str) -> Any:
    try:
        tp = topics.type_for_key(key)
    except ValueError:
        return None
    name = repr(tp)  # decoders are built once per type, not per key
    dec = _decoders.get(name)
    if dec is None:
        dec = _decoders[name] = msgspec.json.Decoder(tp)
    return dec


def read_messages(
    path: str | Path, topics: Iterable[str] | None = None
) -> Iterator[tuple[str, int, WireMessage]]:
    """Yield `(key, log_time_ns, message)` for every decodable bus message of a log.

    Recorder meta channels, unknown keys and payloads that do not decode as their key's type
    are skipped. Works on crashed (unfinished) files too.

    Args:
        path: an MCAP file written by the recorder (or `recover`).
        topics: exact keys or Zenoh patterns to keep (default: all).

    Raises:
        LogReadError: the file is missing or not MCAP.
    """
    reader = LogReader(path)
    by_channel: dict[int, Any] = {}
    for m in reader.messages(topics):
        dec = by_channel.get(m.channel_id, False)
        if dec is False:
            dec = None if is_meta_topic(m.topic) else _decoder(m.topic)
            by_channel[m.channel_id] = dec
        if dec is None:
            continue
        try:
            msg = dec.decode(m.data)
        except (msgspec.DecodeError, msgspec.ValidationError):
            continue
        yield m.topic, m.log_ns, msg


# --- recovery ----------------------------------------------------------------------------


class RecoverReport(msgspec.Struct, kw_only=True):
    """What `recover` found and wrote."""

    source: str
    output: str
    messages: int
    channels: int
    was_complete: bool
    stop_reason: str
    damaged_records: int
    missing_seq: int


def recover(src: str | Path, dst: str | Path, *, compression: str = "zstd") -> RecoverReport:
    """Rewrite a (possibly crashed) log into a finished, indexed MCAP file.

    Reads `src` linearly up to the last complete record, keeps schemas, channels, payloads,
    times and non-recorder metadata/attachments as they were, recomputes the gap report from
    the headers, and marks the file facts `recovered=true`.

    Raises:
        LogReadError: `src` is missing or not MCAP.
    """
    reader = LogReader(src)
    cmap: dict[int, int] = {}
    with McapLog(dst, compression=compression) as out:
        for r in reader.records():
            if not isinstance(r, Message):
                continue
            ch = reader.channels.get(r.channel_id)
            if ch is None:
                continue
            cid = cmap.get(r.channel_id)
            if cid is None:
                sc = reader.schemas.get(ch.schema_id)
                data: dict[str, Any] | bytes
                if sc is None:
                    name, data, enc = UNKNOWN_SCHEMA_NAME, UNKNOWN_SCHEMA, "jsonschema"
                else:
                    name, data, enc = sc.name, sc.data, sc.encoding
                meta = {k: v for k, v in ch.metadata.items() if k != "triplebus.type"}
                cid = cmap[r.channel_id] = out.channel(
                    ch.topic, name, data, encoding=enc, metadata=meta
                )
            if not is_meta_topic(ch.topic):
                h = parse_header(r.data)
                if h is not None:
                    out.gaps.observe(h[0], h[2])
            out.write_on(cid, r.data, r.log_time, r.publish_time, r.sequence)
        for a in reader.attachments:
            if a.name != GAPS_ATTACHMENT:
                out.attachment(a.name, a.media_type, a.data)
        for name, d in reader.metadata:
            if name not in (INFO_METADATA, GAPS_METADATA):
                out.metadata(name, d)
        info = reader.meta(INFO_METADATA) or {}
        out.info.update({k: v for k, v in info.items() if k not in ("messages", "library")})
        out.finish(
            {
                "recovered": "true",
                "recovered_from": Path(src).name,
                "finished_cleanly": "true" if reader.complete else "false",
                "recover_stop_reason": reader.stop_reason,
            }
        )
        return RecoverReport(
            source=str(src),
            output=str(dst),
            messages=out.messages,
            channels=len(cmap),
            was_complete=reader.complete,
            stop_reason=reader.stop_reason,
            damaged_records=reader.bad_chunks,
            missing_seq=out.gaps.missing_total,
        )


# --- comparison --------------------------------------------------------------------------

DEFAULT_IGNORE: frozenset[str] = frozenset(
    {
        # header ids and times
        "msg_id",
        "parent_id",
        "episode_id",
        "sender",
        "sent_ns",
        "seq",
        # payload fields that hold another message's id
        "proposal_id",
        # wall-clock measurements and instance names inside payloads
        "latency_s",
        "wall_time_s",
        "stage_latency_s",
        "llm_latency_s",
        "worker",
    }
)


class Comparison(msgspec.Struct, kw_only=True):
    """Result of `compare_payloads`: `equal`, and one line per difference found."""

    equal: bool
    compared: int
    differences: list[str] = []


def _strip(obj: Any, ignore: Collection[str]) -> Any:
    if isinstance(obj, dict):
        return {k: _strip(v, ignore) for k, v in obj.items() if k not in ignore}
    if isinstance(obj, list):
        return [_strip(v, ignore) for v in obj]
    return obj


def json_diff(a: Any, b: Any, path: str = "$") -> list[str]:
    """Differences between two JSON-like values, one `path: a -> b` line each."""
    if isinstance(a, dict) and isinstance(b, dict):
        out: list[str] = []
        for k in sorted(set(a) | set(b), key=str):
            if k not in b:
                out.append(f"{path}.{k}: removed (was {_short(a[k])})")
            elif k not in a:
                out.append(f"{path}.{k}: added {_short(b[k])}")
            else:
                out.extend(json_diff(a[k], b[k], f"{path}.{k}"))
        return out
    if isinstance(a, list) and isinstance(b, list):
        out = []
        for i in range(max(len(a), len(b))):
            if i >= len(b):
                out.append(f"{path}[{i}]: removed (was {_short(a[i])})")
            elif i >= len(a):
                out.append(f"{path}[{i}]: added {_short(b[i])}")
            else:
                out.extend(json_diff(a[i], b[i], f"{path}[{i}]"))
        return out
    return [] if a == b else [f"{path}: {_short(a)} -> {_short(b)}"]


def _short(v: Any, n: int = 80) -> str:
    s = repr(v)
    return s if len(s) <= n else s[: n - 3] + "..."


def _as_builtins(item: Any) -> Any:
    if isinstance(item, tuple) and len(item) == 3 and isinstance(item[2], WireMessage):
        item = item[2]
    if isinstance(item, bytes | bytearray | memoryview):
        return msgspec.json.decode(bytes(item))
    return msgspec.to_builtins(item)


def compare_payloads(
    a_msgs: Iterable[Any],
    b_msgs: Iterable[Any],
    *,
    ignore: Collection[str] = DEFAULT_IGNORE,
    skip_types: Collection[str] = ("Status",),
) -> Comparison:
    """Compare two message sequences position by position, ignoring ids and times.

    Items may be wire `Message`s, raw JSON payload bytes, or `(key, log_ns, Message)` tuples
    from `read_messages`. Fields named in `ignore` are dropped at every depth (by default
    header ids/times and wall-clock latencies); messages whose `type` is in `skip_types`
    (heartbeats by default) are left out of both sequences.

    Returns:
        `Comparison` with `equal` and a readable line per difference.
    """

    def norm(seq: Iterable[Any]) -> list[Any]:
        out = []
        for item in seq:
            b = _as_builtins(item)
            if isinstance(b, dict) and b.get("type") in skip_types:
                continue
            out.append(_strip(b, ignore))
        return out

    a, b = norm(a_msgs), norm(b_msgs)
    diffs: list[str] = []
    if len(a) != len(b):
        diffs.append(f"length: {len(a)} -> {len(b)} messages")
    for i, (x, y) in enumerate(zip(a, b, strict=False)):
        tx = x.get("type") if isinstance(x, dict) else type(x).__name__
        ty = y.get("type") if isinstance(y, dict) else type(y).__name__
        if tx != ty:
            diffs.append(f"#{i}: type {tx} -> {ty}")
            continue
        diffs.extend(f"#{i} {tx} {d}" for d in json_diff(x, y))
    return Comparison(equal=not diffs, compared=min(len(a), len(b)), differences=diffs)
