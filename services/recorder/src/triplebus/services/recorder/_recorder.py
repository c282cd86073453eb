"""`Recorder`: every payload of a namespace into rotating, crash-safe MCAP files.

Threading: the bus subscription thread only appends `(key, payload, recv_ns)` to a queue.
One writer thread owns the `McapLog`: it drains the queue in batches and, at least every
`flush_s` seconds, closes the open chunk and flushes the file, so a `kill -9` loses at most
that much (the bytes after the last complete chunk are dropped by `recover`).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import msgspec
from triplebus.runtime import Node, stop_on_signals
from triplebus.schemas import topics
from triplebus.services.recorder._config import RecorderConfig
from triplebus.services.recorder._errors import RecorderError
from triplebus.services.recorder._log import McapLog

__all__ = ["Recorder", "RecorderStats", "run"]

log = logging.getLogger("triplebus.recorder")

_STOP: Any = object()
_BATCH = 2048
_POLL_S = 0.005


class RecorderStats(msgspec.Struct, kw_only=True):
    """Running totals of one recorder (all files)."""

    received: int = 0
    written: int = 0
    files: int = 0
    flushes: int = 0
    peer_events: int = 0
    unknown: int = 0
    missing: int = 0
    throttled: int = 0


class Recorder:
    """Writes what it is given into rotating MCAP files on its own writer thread.

    `submit` and `peer` are safe from any thread (bus callbacks); everything touching the file
    runs on the writer thread. Use as a context manager; `close()` drains what was submitted,
    finishes the current file and is idempotent.

    Args:
        config: output, rotation, chunk and flush settings (`config.node.ns` names the files'
            namespace).
        instance: the recording node's instance name, stored in each file's metadata.
    """

    def __init__(self, config: RecorderConfig, *, instance: str = "") -> None:
        self.config = config
        self.ns = config.node.ns
        self.instance = instance
        self.stats = RecorderStats()
        self.files: list[Path] = []
        self.error: BaseException | None = None
        self._q: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._alive: dict[tuple[str, str], None] = {}
        self._log: McapLog | None = None
        self._file_started = 0.0
        self._pending_bytes = 0
        self._file_written = 0
        self._closed = False
        self._close_lock = threading.Lock()
        self._run_id = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
        self._open(index=0, previous_last=None)
        self._thread = threading.Thread(target=self._loop, name="recorder-writer", daemon=True)
        self._thread.start()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def current(self) -> Path:
        """The file being written."""
        return self.files[-1]

    # --- producer side (any thread) -----------------------------------------------------

    def submit(self, key: str, payload: bytes, recv_ns: int) -> None:
        """Queue one bus payload; blocks briefly when the writer is `queue_limit` behind."""
        self.stats.received += 1
        if self._q.qsize() > self.config.queue_limit:
            # Slowing the subscription thread fills Zenoh's FIFO, and BLOCK congestion
            # control then slows the publishers: nothing is dropped, memory stays bounded.
            self.stats.throttled += 1
            low = self.config.queue_limit // 2
            while self._q.qsize() > low and not self._closed and self._thread.is_alive():
                time.sleep(0.0005)
        self._q.put((key, payload, recv_ns))

    def peer(self, role: str, instance: str, alive: bool) -> None:
        """Queue a liveliness join/leave (`Node.on_peer` callback signature)."""
        self._q.put((role, instance, alive, time.time_ns(), None))

    # --- writer thread ------------------------------------------------------------------

    def _path(self, index: int) -> Path:
        c = self.config
        if c.path:
            p = Path(c.path)
            return p if index == 0 else p.with_name(f"{p.stem}-{index:03d}{p.suffix or '.mcap'}")
        return Path(c.output_dir) / f"{c.prefix}-{self._run_id}-{index:03d}.mcap"

    def _open(self, index: int, previous_last: dict[str, int] | None) -> None:
        path = self._path(index)
        info = {
            "ns": self.ns,
            "recorder": self.instance,
            "file_index": str(index),
            "run_id": self._run_id,
            "previous_file": self.files[-1].name if self.files else "",
            "flush_s": str(self.config.flush_s),
        }
        self._log = McapLog(
            path,
            chunk_bytes=self.config.chunk_bytes,
            compression=self.config.compression,
            info=info,
            previous_last=previous_last,
        )
        self.files.append(path)
        self.stats.files += 1
        self._file_started = time.monotonic()
        self._pending_bytes = 0
        self._file_written = 0
        # Each file stands alone: it starts with who is on the bus right now.
        now = time.time_ns()
        for role, inst in self._alive:
            self._log.peer_event(self.ns, role, inst, True, now)

    def _finish_current(self, info: dict[str, str]) -> None:
        lg = self._log
        if lg is None:
            return
        self.stats.unknown += sum(lg.unknown_keys.values())
        self.stats.missing += lg.gaps.missing_total
        lg.finish(info)

    def _rotate(self) -> None:
        assert self._log is not None
        index = len(self.files)
        last = self._log.gaps.last_seqs()
        self._finish_current({"next_file": self._path(index).name, "rotated": "true"})
        self._open(index, last)

    def _handle(self, item: Any) -> None:
        lg = self._log
        assert lg is not None
        if len(item) == 3:
            key, payload, recv_ns = item
            lg.write(key, payload, recv_ns)
            self.stats.written += 1
            self._file_written += 1
            self._pending_bytes += len(payload) + 40
        else:
            role, inst, alive, t_ns, _ = item
            if alive:
                self._alive[(role, inst)] = None
            else:
                self._alive.pop((role, inst), None)
            lg.peer_event(self.ns, role, inst, alive, t_ns)
            self.stats.peer_events += 1

    def _maybe_rotate(self, now: float) -> None:
        c = self.config
        assert self._log is not None
        # The open chunk holds at most chunk_bytes; what is beyond that is already in tell().
        size = self._log.tell() + min(self._pending_bytes, c.chunk_bytes)
        too_big = c.rotate_bytes and size >= c.rotate_bytes
        # An idle bus does not produce a trail of empty files.
        too_old = c.rotate_s and now - self._file_started >= c.rotate_s and self._file_written
        if too_big or too_old:
            self._rotate()

    def _loop(self) -> None:
        c = self.config
        deadline = time.monotonic() + c.flush_s
        try:
            while True:
                stop = False
                handled = 0
                for _ in range(_BATCH):
                    try:
                        item = self._q.get_nowait()
                    except queue.Empty:
                        break
                    if item is _STOP:
                        stop = True
                        break
                    self._handle(item)
                    handled += 1
                    if handled % 256 == 0:
                        self._maybe_rotate(time.monotonic())
                if stop:
                    return
                now = time.monotonic()
                if handled == 0:
                    # Poll instead of waking per message: a sparse stream then costs the
                    # recorder one wake-up per _POLL_S, not one per message, which keeps it
                    # off the CPU that the publishers' latency depends on.
                    time.sleep(max(0.0, min(_POLL_S, deadline - now)))
                    now = time.monotonic()
                assert self._log is not None
                if now >= deadline:
                    if self._log.flush():
                        self.stats.flushes += 1
                    self._pending_bytes = 0
                    deadline = now + c.flush_s
                self._maybe_rotate(now)
        except BaseException as exc:  # surfaced by close() / run(); the file keeps what was flushed
            log.exception("recorder writer failed")
            self.error = exc

    # --- lifecycle ----------------------------------------------------------------------

    def close(self) -> None:
        """Drain the queue, finish the current file (idempotent).

        Raises:
            RecorderError: the writer thread had failed (the cause is chained).
        """
        with self._close_lock:
            if self._closed:
                return
            self._closed = True
        self._q.put(_STOP)
        self._thread.join()
        if self.error is None:
            self._finish_current({})
        else:
            raise RecorderError(
                f"recording to {self.current} failed: {self.error!r}; data up to the last "
                f"flush is in the file (run `triplebus record --recover` on it)"
            ) from self.error


def run(config: RecorderConfig, *, ready: threading.Event | None = None) -> int:
    """The recorder process: join the bus, record until SIGINT/SIGTERM, finish the file.

    Returns:
        0 on a clean stop, 1 if writing failed.
    """
    stop = stop_on_signals()
    with Node(config.node) as node:
        rec = Recorder(config, instance=node.instance)
        try:
            node.on_peer(rec.peer)
            # on_peer only reports changes from now on: add who is already known.
            for role in topics.ROLES:
                for inst in node.peers(role):
                    rec.peer(role, inst, True)
            node.subscribe_raw(topics.everything(node.ns), rec.submit, poll_s=config.poll_s)
            node.announce()
            log.info("recording %s to %s", topics.everything(node.ns), rec.current)
            print(f"recording {topics.everything(node.ns)} -> {rec.current}", flush=True)
            if ready is not None:
                ready.set()
            while not stop.wait(0.2):
                if rec.error is not None:
                    break
            _take_in_flight(node)
        finally:
            node.close()  # no more callbacks into the recorder after this
            failed = _finish(rec)
    if failed:
        return 1
    print(f"recorded {rec.stats.written} messages into {len(rec.files)} file(s)", flush=True)
    for f in rec.files:
        print(f"  {f}", flush=True)
    return 0


def _take_in_flight(node: Node, quiet_s: float = 0.2, limit_s: float = 2.0) -> None:
    """Keep receiving after a stop until nothing has arrived for `quiet_s` (at most
    `limit_s`): what was published just before the stop is still queued or on the wire, and
    closing the subscription would drop it."""
    deadline = time.monotonic() + limit_s
    seen = -1
    while node.stats.received != seen and time.monotonic() < deadline:
        seen = node.stats.received
        time.sleep(quiet_s)


def _finish(rec: Recorder) -> bool:
    try:
        rec.close()
    except RecorderError as exc:
        print(f"error: {exc}", flush=True)
        return True
    return False
