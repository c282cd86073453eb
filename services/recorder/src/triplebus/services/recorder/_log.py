"""`McapLog`: a small typed wrapper over `mcap.writer.Writer` for triplebus traffic.

Schema and channel are registered lazily: one channel per key expression, one schema per
message (union) type. Payload bytes are stored exactly as they travelled; only the header is
parsed (cheaply) for publish time, sequence and gap accounting.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import IO, Any

import msgspec
from mcap.writer import CompressionType, Writer
from triplebus.schemas import CameraFrame, Event, json_schema, schema_name, topics
from triplebus.services.recorder._errors import RecorderError, TopicTypeChanged
from triplebus.services.recorder._foxglove import (
    RAW_IMAGE_SCHEMA,
    RAW_IMAGE_SCHEMA_NAME,
    image_topic,
    raw_image,
)
from triplebus.services.recorder._gaps import GapTracker
from triplebus.services.recorder._meta import (
    GAPS_ATTACHMENT,
    GAPS_METADATA,
    INFO_METADATA,
    UNKNOWN_SCHEMA,
    UNKNOWN_SCHEMA_NAME,
    PeerEvent,
    liveliness_topic,
    peer_event_schema,
)

__all__ = ["LIBRARY", "McapLog", "account", "parse_header"]

LIBRARY = "triplebus-recorder/0.1"
_UINT32 = 0xFFFFFFFF
_FRAME_TAG = b'"type":"CameraFrame"'
_frame_decoder = msgspec.json.Decoder(CameraFrame)
_event_decoder = msgspec.json.Decoder(Event)


class _Hdr(msgspec.Struct, kw_only=True):
    sender: str = ""
    sent_ns: int = 0
    seq: int = 0
    episode_id: str = ""


class _Envelope(msgspec.Struct, kw_only=True):
    header: _Hdr | None = None


_envelope = msgspec.json.Decoder(_Envelope)


def parse_header(payload: bytes) -> tuple[str, int, int] | None:
    """(sender, sent_ns, seq) of a wire payload, or None if it has no readable header.

    Decodes only the header; every other field is skipped by msgspec without building it.
    """
    try:
        h = _envelope.decode(payload).header
    except (msgspec.DecodeError, msgspec.ValidationError):
        return None
    if h is None:
        return None
    return h.sender, h.sent_ns, h.seq


class McapLog:
    """One MCAP file of triplebus traffic. Not thread-safe: one writer thread owns it.

    Use as a context manager; `finish()` is idempotent and writes the gap report and file
    facts as metadata before the summary.

    Args:
        out: a path or a binary stream.
        chunk_bytes: uncompressed size that closes a chunk.
        compression: "zstd" or "none".
        info: extra string facts for the `triplebus.recorder` metadata record.
        previous_last: last seq per sender of the previous file (gap continuity on rotation).
    """

    def __init__(
        self,
        out: str | Path | IO[bytes],
        *,
        chunk_bytes: int = 1024 * 1024,
        compression: str = "zstd",
        info: dict[str, str] | None = None,
        previous_last: dict[str, int] | None = None,
    ) -> None:
        if isinstance(out, str | Path):
            self.path: Path | None = Path(out)
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._stream: IO[bytes] = self.path.open("wb")
            self._owns_stream = True
        else:
            self.path, self._stream, self._owns_stream = None, out, False
        comp = CompressionType.ZSTD if compression == "zstd" else CompressionType.NONE
        self._writer = Writer(self._stream, chunk_size=chunk_bytes, compression=comp)
        self._writer.start(profile="", library=LIBRARY)
        self._stream.flush()  # a reader of a just-opened file sees a valid MCAP prefix
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}  # topic -> (channel id, schema name)
        self.gaps = GapTracker(previous_last)
        self.roles: dict[str, str] = {}  # sender -> the role its heartbeats came under
        self.info = dict(info or {})
        self.started_ns = time.time_ns()
        self.messages = 0
        self.unknown_keys: dict[str, int] = {}
        self.headerless = 0
        self.first_log_ns = 0
        self.last_log_ns = 0
        self._finished = False
        self._dirty = False

    def __enter__(self) -> McapLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.finish()

    @property
    def finished(self) -> bool:
        return self._finished

    def tell(self) -> int:
        """Bytes written to the stream so far (excluding the open chunk)."""
        return self._stream.tell()

    # --- registration --------------------------------------------------------------------

    def _schema_id(self, name: str, data: bytes, encoding: str = "jsonschema") -> int:
        sid = self._schemas.get(name)
        if sid is None:
            sid = self._writer.register_schema(name=name, encoding=encoding, data=data)
            self._schemas[name] = sid
        return sid

    def channel(
        self,
        topic: str,
        name: str,
        schema: dict[str, Any] | bytes,
        *,
        encoding: str = "jsonschema",
        metadata: dict[str, str] | None = None,
    ) -> int:
        """The channel id of `topic`, registering schema and channel on first use.

        Raises:
            TopicTypeChanged: `topic` is already recorded with another schema name.
        """
        have = self._channels.get(topic)
        if have is not None:
            if have[1] != name:
                raise TopicTypeChanged(topic, have[1], name)
            return have[0]
        data = schema if isinstance(schema, bytes) else json.dumps(schema).encode()
        sid = self._schema_id(name, data, encoding)
        meta = {"triplebus.type": name, **(metadata or {})}
        cid = self._writer.register_channel(
            topic=topic, message_encoding="json", schema_id=sid, metadata=meta
        )
        self._channels[topic] = (cid, name)
        return cid

    def _bus_channel(self, key: str, tp: Any) -> int:
        have = self._channels.get(key)
        if have is not None and tp is None:
            return have[0]
        if tp is None:
            try:
                tp = topics.type_for_key(key)
            except ValueError:
                self.unknown_keys[key] = self.unknown_keys.get(key, 0)
                return self.channel(
                    key, UNKNOWN_SCHEMA_NAME, UNKNOWN_SCHEMA, metadata={"triplebus.unknown": "1"}
                )
        return self.channel(key, schema_name(tp), json_schema(tp))

    # --- writing -------------------------------------------------------------------------

    def _check_open(self) -> None:
        if self._finished:
            raise RecorderError(f"{self.path or 'stream'} is finished; open a new McapLog")

    def _times(self, log_ns: int) -> None:
        if self.messages == 0:
            self.first_log_ns = log_ns
        self.last_log_ns = max(self.last_log_ns, log_ns)
        self.messages += 1
        self._dirty = True

    def write(self, key: str, payload: bytes, log_ns: int, tp: Any = None) -> None:
        """Record one bus payload verbatim.

        Args:
            key: the concrete key expression it arrived on (the channel topic).
            payload: the bytes as they travelled.
            log_ns: receive time.
            tp: the message type; default: `topics.type_for_key(key)` (unknown keys go to a
                permissive schema and are counted in `unknown_keys`).

        Raises:
            TopicTypeChanged: `tp` differs from the type the key is recorded with.
        """
        self._check_open()
        cid = self._bus_channel(key, tp)
        if key in self.unknown_keys:
            self.unknown_keys[key] += 1
        h = parse_header(payload)
        if h is None:
            self.headerless += 1
            publish_ns, seq = log_ns, 0
        else:
            sender, publish_ns, seq = h
            self.gaps.observe(sender, seq)
            if "/status/" in key:
                self.roles.setdefault(sender, key.split("/")[-2])
            elif "/event/" in key and (b'"unsent"' in payload or b'"reconnected"' in payload):
                self._accounted(key, payload)
        self._writer.add_message(
            channel_id=cid,
            log_time=log_ns,
            data=payload,
            publish_time=publish_ns,
            sequence=seq & _UINT32,
        )
        self._times(log_ns)
        # msgspec writes the tag first, so a prefix test finds frames without decoding others.
        if _FRAME_TAG in payload[:32]:
            self._image(key, payload, log_ns, publish_ns, seq)

    def _accounted(self, key: str, payload: bytes) -> None:
        """A node's report of sequence numbers that left a gap for a known reason: one it
        used but never published (`unsent`: a request with no instance to send it to), or
        those it published while cut off the bus (`reconnected`). Accounted for, not lost."""
        try:
            ev = _event_decoder.decode(payload)
        except (msgspec.DecodeError, msgspec.ValidationError):
            return
        account(self.gaps, key, ev, self.roles)

    def _image(self, key: str, payload: bytes, log_ns: int, publish_ns: int, seq: int) -> None:
        """Also write a `CameraFrame` as `foxglove.RawImage` on the recorder's image channel."""
        try:
            frame = _frame_decoder.decode(payload)
        except msgspec.DecodeError:
            return  # recorded verbatim above; an undecodable frame just gets no image view
        ns, _ = topics.parse_key(key)
        cid = self.channel(
            image_topic(ns, frame.header.sender),
            RAW_IMAGE_SCHEMA_NAME,
            RAW_IMAGE_SCHEMA,
            metadata={"triplebus.recorder_internal": "1", "triplebus.source_topic": key},
        )
        self.write_on(cid, msgspec.json.encode(raw_image(frame)), log_ns, publish_ns, seq)

    def write_on(
        self, channel_id: int, payload: bytes, log_ns: int, publish_ns: int, seq: int
    ) -> None:
        """Record a payload on a channel from `channel()` (recover, meta channels)."""
        self._check_open()
        self._writer.add_message(
            channel_id=channel_id,
            log_time=log_ns,
            data=payload,
            publish_time=publish_ns,
            sequence=seq & _UINT32,
        )
        self._times(log_ns)

    def peer_event(self, ns: str, role: str, instance: str, alive: bool, t_ns: int) -> None:
        """Record a liveliness join/leave on the recorder's meta channel."""
        self._check_open()
        cid = self.channel(
            liveliness_topic(ns),
            "triplebus.recorder.PeerEvent",
            peer_event_schema(),
            metadata={"triplebus.recorder_internal": "1"},
        )
        ev = PeerEvent(
            ns=ns,
            role=role,
            instance=instance,
            alive=alive,
            event="join" if alive else "leave",
            t_ns=t_ns,
        )
        self.write_on(cid, msgspec.json.encode(ev), t_ns, t_ns, 0)

    def metadata(self, name: str, data: dict[str, str]) -> None:
        """Write an MCAP metadata record now."""
        self._check_open()
        self._writer.add_metadata(name, data)

    def attachment(self, name: str, media_type: str, data: bytes) -> None:
        """Write an MCAP attachment now."""
        self._check_open()
        now = time.time_ns()
        self._writer.add_attachment(
            create_time=now, log_time=now, name=name, media_type=media_type, data=data
        )

    def flush(self) -> bool:
        """Close the open chunk and flush the file; False if nothing was new."""
        if self._finished or not self._dirty:
            return False
        self._writer.flush()  # type: ignore[no-untyped-call]
        self._dirty = False
        return True

    def finish(self, info: dict[str, str] | None = None) -> None:
        """Write gap report, file facts and summary; close an owned stream (idempotent)."""
        if self._finished:
            return
        facts = {
            **self.info,
            **(info or {}),
            "messages": str(self.messages),
            "first_log_ns": str(self.first_log_ns),
            "last_log_ns": str(self.last_log_ns),
            "started_ns": str(self.started_ns),
            "finished_ns": str(time.time_ns()),
            "unknown_keys": str(len(self.unknown_keys)),
            "unknown_messages": str(sum(self.unknown_keys.values())),
            "headerless_messages": str(self.headerless),
            "library": LIBRARY,
        }
        facts.setdefault("finished_cleanly", "true")
        report = self.gaps.report()
        report["unknown_keys"] = dict(self.unknown_keys)
        self._writer.add_metadata(INFO_METADATA, facts)
        self._writer.add_metadata(GAPS_METADATA, self.gaps.metadata())
        now = time.time_ns()
        self._writer.add_attachment(
            create_time=now,
            log_time=now,
            name=GAPS_ATTACHMENT,
            media_type="application/json",
            data=json.dumps(report, indent=1).encode(),
        )
        self._writer.finish()  # type: ignore[no-untyped-call]
        self._finished = True
        self._stream.flush()
        if self._owns_stream:
            self._stream.close()


_MAX_EXPLAINED = 1_000_000
"""The most numbers one `reconnected` event may explain (a node publishes far fewer in a
partition of any length this deployment survives); a wider claim is ignored."""


def account(gaps: GapTracker, key: str, ev: Event, roles: dict[str, str]) -> bool:
    """Apply an event's account of its sender's gaps (see `McapLog._accounted`), if it is
    the sender's own: on `event/<role>/<sender>`, with `<role>` the one the sender's
    heartbeats came under (`roles`, sender -> role; the access table lets a process publish
    status only under its own role), and for numbers below the event's own. Another process
    cannot so explain away a sender's losses. Returns whether it was applied."""
    sender, seq, d = ev.header.sender, ev.header.seq, ev.detail
    parts = key.split("/")
    if len(parts) < 5 or parts[-1] != sender or roles.get(sender) not in (None, parts[-2]):
        return False
    if ev.kind == "unsent" and isinstance(d.get("seq"), int) and d["seq"] < seq:
        gaps.observe_unsent(sender, d["seq"])
        return True
    if ev.kind == "reconnected":
        lo, hi = d.get("lost_seq_from"), d.get("lost_seq_to")
        if (
            isinstance(lo, int)
            and isinstance(hi, int)
            and 1 <= lo <= hi == seq - 1
            and hi - lo < _MAX_EXPLAINED
        ):
            gaps.observe_explained(sender, lo, hi)
            return True
    return False
