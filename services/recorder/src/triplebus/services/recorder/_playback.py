"""Republish a recorded log onto a live bus with its original timing (or scaled, or fast)."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from pathlib import Path

import msgspec
from triplebus.runtime import key_matches
from triplebus.schemas import topics
from triplebus.services.recorder._meta import is_meta_topic
from triplebus.services.recorder._read import LogReader, RawMessage

__all__ = ["PlaybackOptions", "normalize_pattern", "play", "remap_ns", "select"]


class PlaybackOptions(msgspec.Struct, frozen=True, kw_only=True):
    """What to replay and how fast.

    Attributes:
        rate: speed factor on the recorded timing (2.0 = twice as fast).
        fast: ignore timing, publish as fast as the bus takes it.
        include: key patterns to keep (default: everything recorded from the bus).
        exclude: key patterns to drop (applied after `include`).
        start_s: skip this many seconds from the first message of the log.
        window_s: replay only this many seconds after `start_s` (None: to the end).
        loop: how many times to play the selection.
        ns: republish under this namespace instead of the recorded one.
    """

    rate: float = 1.0
    fast: bool = False
    include: list[str] = []
    exclude: list[str] = []
    start_s: float = 0.0
    window_s: float | None = None
    loop: int = 1
    ns: str | None = None


def normalize_pattern(pattern: str) -> str:
    """A pattern without the ``triplebus/<ns>/`` prefix matches under every namespace:
    ``rpc/solver/**`` becomes ``triplebus/*/rpc/solver/**``."""
    if pattern.startswith(topics.PREFIX + "/") or pattern.startswith("**"):
        return pattern
    return f"{topics.PREFIX}/*/{pattern}"


def _matches(patterns: Iterable[str], key: str) -> bool:
    return any(key_matches(p, key) for p in patterns)


def remap_ns(key: str, ns: str) -> str:
    """The same key under another namespace."""
    _, rest = topics.parse_key(key)
    return "/".join((topics.PREFIX, ns, *rest))


def select(paths: Iterable[str | Path], opts: PlaybackOptions) -> list[RawMessage]:
    """The recorded bus messages `opts` selects, in log-time order.

    Recorder meta channels are never selected: they are not bus traffic.
    """
    inc = [normalize_pattern(p) for p in opts.include]
    exc = [normalize_pattern(p) for p in opts.exclude]
    msgs: list[RawMessage] = []
    keep: dict[str, bool] = {}
    for path in paths:
        for m in LogReader(path).messages():
            ok = keep.get(m.topic)
            if ok is None:
                ok = not is_meta_topic(m.topic) and m.topic.startswith(topics.PREFIX + "/")
                ok = ok and (not inc or _matches(inc, m.topic)) and not _matches(exc, m.topic)
                keep[m.topic] = ok
            if ok:
                msgs.append(m)
    msgs.sort(key=lambda m: m.log_ns)
    if not msgs:
        return msgs
    t0 = msgs[0].log_ns + int(opts.start_s * 1e9)
    t1 = None if opts.window_s is None else t0 + int(opts.window_s * 1e9)
    return [m for m in msgs if m.log_ns >= t0 and (t1 is None or m.log_ns < t1)]


def play(
    publish: Callable[[str, bytes], None],
    msgs: list[RawMessage],
    opts: PlaybackOptions,
    *,
    on_message: Callable[[int], None] | None = None,
    sleep: Callable[[float], None] = time.sleep,
) -> int:
    """Publish `msgs` `opts.loop` times, keeping their recorded spacing scaled by `opts.rate`.

    Args:
        publish: where payloads go (normally `Node.publish_raw`).
        msgs: from `select`.
        opts: timing and namespace options.
        on_message: called with the running count after each publish (progress).

    Returns:
        How many payloads were published.
    """
    if opts.rate <= 0:
        raise ValueError(f"rate must be > 0, got {opts.rate}")
    n = 0
    keys: dict[str, str] = {}
    for _ in range(max(1, opts.loop)):
        if not msgs:
            break
        base = msgs[0].log_ns
        start = time.monotonic()
        for m in msgs:
            if not opts.fast:
                # Schedule against the loop start, not the previous message: no drift.
                wait = start + (m.log_ns - base) / 1e9 / opts.rate - time.monotonic()
                if wait > 0:
                    sleep(wait)
            key = keys.get(m.topic)
            if key is None:
                key = keys[m.topic] = remap_ns(m.topic, opts.ns) if opts.ns else m.topic
            publish(key, m.data)
            n += 1
            if on_message is not None:
                on_message(n)
    return n
