"""`replay` backend: answers from recorded `LLMExchange` messages, without a model.

A call is matched by role and the exact rendered prompt (every message's role and content).
Identical prompts recorded several times are answered in recorded order; a prompt that was
never recorded, or whose recorded answers are used up, raises `ReplayMiss` saying where the
closest recorded prompt diverges, which is usually the quickest way to see why an episode
took another path than the recording.
"""

from __future__ import annotations

import hashlib
import struct
import threading
import time
from collections import deque
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import msgspec
from triplebus.llm._errors import (
    LOOPING,
    LLMConfigError,
    LLMTruncated,
    ReplayedError,
    ReplayMiss,
)
from triplebus.llm._types import LLMCall, LLMReply
from triplebus.schemas import ChatMessage, LLMExchange

__all__ = ["ReplayBackend", "prompt_digest", "read_exchanges"]

_exchange_decoder = msgspec.json.Decoder(LLMExchange)
_key_encoder = msgspec.json.Encoder()


def _key(messages: Sequence[ChatMessage]) -> bytes:
    return _key_encoder.encode([(m.role, m.content) for m in messages])


def prompt_digest(role: str, messages: Sequence[ChatMessage]) -> str:
    """A short stable digest naming one prompt (role + messages) in logs and errors."""
    return "sha256:" + hashlib.sha256(role.encode() + b"\0" + _key(messages)).hexdigest()[:12]


def _flat(messages: Sequence[ChatMessage]) -> str:
    return "\n".join(f"[{m.role}] {m.content}" for m in messages)


class ReplayBackend:
    """Answer calls from recorded exchanges (thread-safe).

    Args:
        exchanges: recorded `LLMExchange` messages, in recorded order.
        model: label of this backend instance (the reply carries the recorded model).
        skip_errors: drop exchanges that recorded a failure; by default a failed recorded
            call is replayed as a `ReplayedError`, so retries happen as they did.
    """

    name = "replay"

    def __init__(
        self,
        exchanges: Iterable[LLMExchange],
        *,
        model: str = "replay",
        skip_errors: bool = False,
    ) -> None:
        self.model = model
        self._lock = threading.Lock()
        self._queues: dict[tuple[str, bytes], deque[LLMExchange]] = {}
        self._seen: dict[str, list[Sequence[ChatMessage]]] = {}
        self._counts: dict[tuple[str, bytes], int] = {}
        self._total = 0
        for ex in exchanges:
            if skip_errors and ex.error:
                continue
            k = (ex.role, _key(ex.messages))
            if k not in self._queues:
                self._queues[k] = deque()
                self._seen.setdefault(ex.role, []).append(ex.messages)
            self._queues[k].append(ex)
            self._counts[k] = self._counts.get(k, 0) + 1
            self._total += 1

    @classmethod
    def from_exchanges(cls, exchanges: Iterable[LLMExchange], **kwargs: Any) -> ReplayBackend:
        """Build from exchanges already in memory (e.g. read by the recorder)."""
        return cls(exchanges, **kwargs)

    @classmethod
    def from_mcap(cls, path: str | Path, **kwargs: Any) -> ReplayBackend:
        """Build from the `LLMExchange` messages of an MCAP log (see `read_exchanges`)."""
        kwargs.setdefault("model", f"replay:{Path(path).name}")
        return cls(read_exchanges(path), **kwargs)

    @property
    def remaining(self) -> int:
        """How many recorded answers are still unused."""
        with self._lock:
            return sum(len(q) for q in self._queues.values())

    @property
    def total(self) -> int:
        """How many exchanges were loaded."""
        return self._total

    def complete(self, call: LLMCall) -> LLMReply:
        """The next recorded answer for this role and prompt.

        Raises:
            ReplayMiss: no recorded exchange matches, or all matching ones were used.
            LLMTruncated: the matching recorded answer was cut off at its token budget.
            ReplayedError: the matching recorded call had failed otherwise (unless
                `skip_errors`).
        """
        t0 = time.monotonic()
        k = (call.role, _key(call.messages))
        with self._lock:
            q = self._queues.get(k)
            ex = q.popleft() if q else None
        if ex is None:
            raise ReplayMiss(
                role=call.role,
                digest=prompt_digest(call.role, call.messages),
                prompt_preview=_flat(call.messages)[:120],
                detail=self._miss_detail(call, used_up=q is not None),
            )
        if ex.error.startswith("LLMTruncated"):
            # A cut-off is replayed as one, so the role (and `LLMClient.ask`'s retry with a
            # larger budget) takes the same path as in the recorded run.
            budget = ex.params.get("max_tokens", 0)
            raise LLMTruncated(
                model=ex.model,
                max_tokens=budget if isinstance(budget, int) else 0,
                got=ex.response,
                prompt_tokens=ex.prompt_tokens,
                completion_tokens=ex.completion_tokens,
                repeating=LOOPING in ex.error,  # as the recorded run decided
            )
        if ex.error:
            raise ReplayedError(
                role=call.role,
                digest=prompt_digest(call.role, call.messages),
                recorded_error=ex.error,
            )
        return LLMReply(
            text=ex.response,
            model=ex.model,
            backend=self.name,
            latency_s=time.monotonic() - t0,
            prompt_tokens=ex.prompt_tokens,
            completion_tokens=ex.completion_tokens,
        )

    def _miss_detail(self, call: LLMCall, *, used_up: bool) -> str:
        if used_up:
            n = self._counts[(call.role, _key(call.messages))]
            return f"all {n} recorded answer(s) for this prompt were already used"
        recorded = self._seen.get(call.role, [])
        if not recorded:
            roles = sorted(self._seen)
            return f"no exchange of this role recorded (roles recorded: {roles})"
        asked = _flat(call.messages)
        best, best_at = "", -1
        for msgs in recorded:
            text = _flat(msgs)
            at = _common_prefix(text, asked)
            if at > best_at:
                best, best_at = text, at
        lo = max(0, best_at - 40)
        return (
            f"{len(recorded)} different prompt(s) recorded for this role; the closest "
            f"diverges at char {best_at}: recorded {best[lo : best_at + 60]!r} "
            f"vs asked {asked[lo : best_at + 60]!r}"
        )


def _common_prefix(a: str, b: str) -> int:
    n = min(len(a), len(b))
    i = 0
    while i < n and a[i] == b[i]:
        i += 1
    return i


def _is_exchange_schema(name: str) -> bool:
    # A channel of type LLMExchange is named `triplebus.LLMExchange`; a union channel
    # `triplebus.A|LLMExchange|...` may carry exchanges among other messages.
    if not name.startswith("triplebus."):
        return False
    return "LLMExchange" in name.removeprefix("triplebus.").split("|")


def read_exchanges(path: str | Path, *, strict: bool = False) -> Iterator[LLMExchange]:
    """Yield the `LLMExchange` messages of an MCAP file in file (recorded) order.

    Reads channels whose schema is `triplebus.LLMExchange` (or a union holding it) with JSON
    payloads; other messages on a union channel are skipped. The file is read front to back,
    so a log whose recorder died (no footer, cut-off last record) still yields everything
    before the damage; `strict=True` raises there instead.

    Raises:
        LLMConfigError: the `mcap` package is missing, the file is missing or not MCAP, an
            LLMExchange payload does not decode, or (`strict`) the file is cut off.
    """
    try:
        from mcap.exceptions import EndOfFile, McapError, RecordLengthLimitExceeded
        from mcap.records import Channel, Message, Schema
        from mcap.stream_reader import StreamReader
    except ImportError as e:
        raise LLMConfigError(
            "cannot read MCAP replay files",
            expected="the `mcap` package",
            got="ImportError",
            hint="Install triplebus-recorder (or `mcap`) next to this role.",
        ) from e
    p = Path(path).expanduser()
    try:
        f = p.open("rb")
    except OSError as e:
        raise LLMConfigError(
            f"cannot open replay file {str(p)!r}",
            expected="a readable MCAP file",
            got=f"{type(e).__name__}: {e.strerror or e}",
            hint="Fix `replay_file` in the role's model config.",
        ) from e
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str, str]] = {}  # id -> (topic, encoding, schema name)
    with f:
        records = iter(StreamReader(f).records)
        while True:
            try:
                rec = next(records, None)
            except (EndOfFile, RecordLengthLimitExceeded, struct.error) as e:
                # A recorder killed mid-write leaves a partial last record: keep what came
                # before it, which is what a replay of the crashed episode needs.
                if strict or f.tell() <= 8:
                    raise _unreadable(p, e) from e
                return
            except McapError as e:
                raise _unreadable(p, e) from e
            if rec is None:
                return
            if isinstance(rec, Schema):
                schemas[rec.id] = rec.name
            elif isinstance(rec, Channel):
                channels[rec.id] = (rec.topic, rec.message_encoding, schemas.get(rec.schema_id, ""))
            elif isinstance(rec, Message):
                topic, encoding, name = channels.get(rec.channel_id, ("", "", ""))
                if encoding != "json" or not _is_exchange_schema(name):
                    continue
                try:
                    yield _exchange_decoder.decode(rec.data)
                except msgspec.ValidationError as e:
                    if name == "triplebus.LLMExchange":
                        raise _corrupt(p, topic, rec.log_time, e) from e
                    # a union channel: this payload is another message type
                except msgspec.DecodeError as e:
                    raise _corrupt(p, topic, rec.log_time, e) from e


def _unreadable(p: Path, e: Exception) -> LLMConfigError:
    return LLMConfigError(
        f"replay file {str(p)!r} is not a readable MCAP log",
        expected="an MCAP file written by the triplebus recorder",
        got=f"{type(e).__name__}: {e}",
        hint="Check the path; the recorder's `recover` rewrites a damaged log.",
    )


def _corrupt(p: Path, topic: str, log_time: int, e: Exception) -> LLMConfigError:
    return LLMConfigError(
        f"corrupt LLMExchange in {str(p)!r} on {topic!r} at log time {log_time}",
        expected="a JSON LLMExchange payload",
        got=str(e),
        hint="The log may come from an incompatible triplebus version; re-record it.",
    )
