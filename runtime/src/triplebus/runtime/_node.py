"""`Node`: one process's typed presence on Zenoh.

Threading model: Zenoh delivers samples into a Rust FIFO per subscription; one Python thread
per subscription pulls from it, decodes with the decoder built once for that topic, and calls
the callback. Zenoh's own threads therefore never run Python code of ours and never block.
Request handlers run on their own threads so a slow handler (an LLM call) never stalls the
subscription threads, control messages or heartbeats; requests wait for them in a bounded
queue per sender, taken round-robin (`_Scheduler`). Callbacks of different subscriptions may
run concurrently.
"""

from __future__ import annotations

import atexit
import contextlib
import functools
import logging
import os
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from typing import Any, NamedTuple

import msgspec
from triplebus.runtime._bus import (
    Handler,
    PeerCallback,
    PeerTable,
    Pending,
    ReplyCache,
    ReplyKey,
    answer,
    busy_reply,
    draining_reply,
    envelope,
    error_reply,
    header_factory,
    request_loop,
    schema_mismatch_reply,
    unguessable,
)
from triplebus.runtime._config import NodeConfig, default_instance, zenoh_config
from triplebus.runtime._signals import stop_on_signals
from triplebus.runtime.errors import (
    BusError,
    DecodeError,
    NoPeer,
    PeerLost,
)
from triplebus.schemas import Event, Header, Message, Status, schema_name, topics
from triplebus.schemas.topics import Topic

__all__ = ["Node", "NodeStats", "TypedPublisher", "each_sample"]

log = logging.getLogger("triplebus.node")

_FIFO_CAPACITY = 65536
_JOIN_TIMEOUT_S = 5.0

# A subscription thread's body, given the FIFO's blocking `recv` and its `try_recv`.
_Loop = Callable[[Callable[[], Any], Callable[[], Any]], None]


def _hard_exit(instance: str, grace: float) -> None:
    log.error("%s did not close within %.0f s; exiting without further cleanup", instance, grace)
    logging.shutdown()
    os._exit(3)


class NodeStats(msgspec.Struct, kw_only=True):
    """Counters a node reports in its heartbeat."""

    received: int = 0
    published: int = 0
    dropped_malformed: int = 0
    callback_errors: int = 0
    handled: int = 0
    in_flight: int = 0


class _Sub:
    """One subscription: a Zenoh subscriber with a FIFO and the thread that drains it.

    `loop(recv, try_recv)` is the thread's body: it receives until that raises
    `zenoh.ZError` (the channel closed because the subscriber was undeclared) and handles
    each sample. Loops take what is queued with `try_recv` and block in `recv` only when the
    FIFO is empty: `recv` releases the GIL and waits on the channel even when a sample is
    ready. Measured on this 2-core VM, one process flooding another with 256 B: 720 k ->
    825 k msg/s received raw, 474 k -> 574 k msg/s received and decoded.
    """

    def __init__(self, key: str, zsub: Any, loop: _Loop) -> None:
        self.key = key
        self._sub = zsub
        self._closed = False
        chan = zsub.handler
        self._thread = threading.Thread(
            target=loop, args=(chan.recv, chan.try_recv), name=f"sub:{key}", daemon=True
        )
        self._thread.start()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        import zenoh

        with contextlib.suppress(zenoh.ZError):
            self._sub.undeclare()
        if threading.current_thread() is not self._thread:
            self._thread.join(_JOIN_TIMEOUT_S)


def each_sample(on_sample: Callable[[Any], None]) -> _Loop:
    """A subscription loop that hands every sample to `on_sample` (for a FIFO handler's
    `recv`/`try_recv`; raw consumers such as `triplebus bench bus` use it too)."""
    import zenoh

    def loop(recv: Callable[[], Any], try_recv: Callable[[], Any]) -> None:
        while True:
            try:
                sample = try_recv()
                if sample is None:
                    sample = recv()
            except zenoh.ZError:
                return  # channel closed: the subscriber was undeclared
            on_sample(sample)

    return loop


class TypedPublisher:
    """Publishes messages of a topic's type on its key: `put(msg)`.

    `put` is a closure rather than a method: it runs once per message, and reading its
    state from closure cells instead of slots cuts this layer's own cost per message from
    0.26 to 0.21 µs. The type check is done once per message class, and a message of
    exactly the topic's type skips even the set lookup.
    """

    __slots__ = ("put", "topic")

    def __init__(self, node: Node, topic: Topic) -> None:
        self.topic = topic
        self.put: Callable[[Message], None] = _typed_put(
            node._publisher(topic.key).put, topic, node.stats
        )


def _typed_put(
    put: Callable[[bytes], None], topic: Topic, stats: NodeStats
) -> Callable[[Message], None]:
    encode = msgspec.json.encode
    expected = topic.type
    ok: set[type] = set()

    def typed_put(msg: Message, _type: type[type] = type) -> None:
        """Encode and publish one message.

        Raises:
            TypeError: the message is not of the topic's type.
        """
        cls = _type(msg)
        if cls is not expected and cls not in ok:
            if not isinstance(msg, expected):
                raise TypeError(
                    f"{cls.__name__} cannot be published on {topic.key!r}, "
                    f"which carries {schema_name(expected)}"
                )
            ok.add(cls)
        put(encode(msg))
        stats.published += 1

    return typed_put


class _Refusal(NamedTuple):
    """Why a request found no room: what its sender and everyone had waiting."""

    from_sender: int
    total: int


class _Scheduler:
    """Requests waiting for the handler threads: one FIFO per sender, taken round-robin.

    A sender's request waits behind at most one request of each other sender, however many
    they have queued, so one sender's burst delays the others by one request, not by all of
    its own. Both the requests of one sender and all of them together are bounded: a flood is
    refused at the door (`submit` says why) instead of growing a queue that every later
    request waits behind.

    `stats.in_flight` counts a request from `submit` until its job has returned (its reply
    is out), so a drained node that waits for in_flight == 0 drops no reply.
    """

    def __init__(
        self,
        *,
        threads: int,
        per_sender: int,
        total: int,
        stats: NodeStats,
        name: str,
    ) -> None:
        self.per_sender, self.total = per_sender, total
        self._stats = stats
        self._cond = threading.Condition()
        # Senders with requests waiting, in the order they are served next.
        self._queues: OrderedDict[str, deque[Callable[[], None]]] = OrderedDict()
        self._waiting = 0
        self._closed = False
        self._threads = [
            threading.Thread(target=self._work, name=f"{name}-{i}", daemon=True)
            for i in range(threads)
        ]
        for t in self._threads:
            t.start()

    def submit(self, sender: str, job: Callable[[], None]) -> _Refusal | None:
        """Queue a sender's request (`job` handles it) for a handler thread; None, or why
        there was no room."""
        with self._cond:
            queue = self._queues.get(sender)
            mine = 0 if queue is None else len(queue)
            if mine >= self.per_sender or self._waiting >= self.total or self._closed:
                return _Refusal(mine, self._waiting)
            if queue is None:
                queue = self._queues[sender] = deque()  # a new sender is served last
            queue.append(job)
            self._waiting += 1
            self._stats.in_flight += 1
            self._cond.notify()
        return None

    def _take(self) -> Callable[[], None] | None:
        with self._cond:
            while not self._queues and not self._closed:
                self._cond.wait()
            if self._closed:
                return None
            sender, queue = next(iter(self._queues.items()))
            job = queue.popleft()
            if queue:
                self._queues.move_to_end(sender)  # its next request waits for everyone else's
            else:
                del self._queues[sender]
            self._waiting -= 1
            return job

    def _work(self) -> None:
        while (job := self._take()) is not None:
            try:
                job()
            except Exception:  # a reply that could not be sent must not end the thread
                log.exception("a request's reply could not be sent")
            finally:
                with self._cond:
                    self._stats.in_flight -= 1
                    self._stats.handled += 1

    def close(self) -> None:
        """Drop what waits, let the running handlers finish, join the threads."""
        with self._cond:
            self._closed = True
            self._stats.in_flight -= self._waiting
            self._queues.clear()
            self._waiting = 0
            self._cond.notify_all()
        for t in self._threads:
            if t is not threading.current_thread():  # a handler may close its own node
                t.join()


class _LinkWatch:
    """Whether a client node has a link to its router, checked on each heartbeat; each change
    is logged and published as an `Event` (`disconnected`, then `reconnected`), so a
    deployment's log says when a process was cut off. (Peers on one machine are not watched:
    there the last process left alone is the normal end of a run, not a cut.)

    What the node published while it had no link is lost. The cut is noticed only when Zenoh
    closes the link (after the lease, without traffic), so the `reconnected` event names the
    sequence numbers that may be lost: everything after the last status published before
    `window_s` (twice the lease and a heartbeat) before the cut was noticed, up to the one
    before the event's own. A recorder counts those gaps as explained, not missing.
    """

    def __init__(self, node: Node, window_s: float) -> None:
        self.node = node
        self.window_s = window_s
        self.linked_once = False
        self.down_at: float | None = None  # monotonic time the cut was noticed
        self.lost_from = 0
        # (time, seq of the status published then), while linked
        self.history: deque[tuple[float, int]] = deque(maxlen=4096)

    def _linked(self) -> bool:
        # A client's links are to what it dialled: a router, or a peer that listens for it.
        info = self.node._session.info
        return any(True for _ in info.routers_zid()) or any(True for _ in info.peers_zid())

    def check(self, last_seq: int) -> None:
        """On each heartbeat, before its status; `last_seq`: the previous status's seq."""
        now = time.monotonic()
        linked = self._linked()
        if linked and self.down_at is None:
            self.linked_once = True
            if last_seq:
                self.history.append((now, last_seq))
            while len(self.history) > 1 and self.history[1][0] < now - 2 * self.window_s:
                self.history.popleft()
        elif not linked and self.linked_once and self.down_at is None:
            self.down_at = now
            # Everything after the last status sent before the window may be lost.
            before = [q for t, q in self.history if t < now - self.window_s]
            self.lost_from = before[-1] + 1 if before else 1
            log.warning(
                "%s/%s: no link to the bus any more (router or peer); what it publishes is "
                "lost until it reconnects",
                self.node.role,
                self.node.instance,
            )
            self.node.report("disconnected", "no link to the bus (router or peer)")
        elif linked and self.down_at is not None:
            down_s = now - self.down_at
            self.down_at = None
            header = self.node.header()
            log.warning(
                "%s/%s: reconnected to the bus after %.1f s without a link; messages %d..%d "
                "may be lost",
                self.node.role,
                self.node.instance,
                down_s,
                self.lost_from,
                header.seq - 1,
            )
            self.node.publish(
                self.node._event_topic,
                Event(
                    header=header,
                    level="warning",
                    kind="reconnected",
                    message=f"reconnected after {down_s:.1f} s without a link to the bus "
                    f"(from noticing the cut, which takes about a lease); messages "
                    f"{self.lost_from}..{header.seq - 1} may be lost",
                    detail={
                        "down_s": round(down_s, 3),
                        "lost_seq_from": self.lost_from,
                        "lost_seq_to": header.seq - 1,
                    },
                ),
            )
            self.history.clear()


class Node:
    """A process on the bus: typed pub/sub, request/reply, liveliness, heartbeat.

    Use as a context manager; `close()` is idempotent and also runs at interpreter exit.

    Args:
        config: identity and bus settings.

    Raises:
        BusError: the Zenoh session could not be opened.
    """

    def __init__(self, config: NodeConfig) -> None:
        import zenoh

        self.config = config
        self.ns = config.ns
        self.role = config.role
        self.instance = config.instance or default_instance(config.role)
        self.stats = NodeStats()
        self.header: Callable[..., Header] = header_factory(self.instance)
        self._peers = PeerTable()
        self._pending = Pending(on_foreign=self._foreign_reply)
        self._replies = ReplyCache()
        self._publishers: dict[str, Any] = {}
        self._pub_lock = threading.Lock()
        self._subs: list[_Sub] = []
        self._reply_subs: dict[str, _Sub] = {}
        self._sub_lock = threading.Lock()
        self._token: Any = None
        self._scheduler: _Scheduler | None = None
        self._state = "starting"
        self._stop = threading.Event()
        self._closed = False
        self._close_lock = threading.Lock()
        self._event_topic = topics.event(self.ns, self.role, self.instance)
        try:
            self._session = zenoh.open(zenoh_config(config.bus))
        except zenoh.ZError as exc:
            raise BusError(
                f"could not open a Zenoh session as {config.bus.mode} "
                f"(listen={config.bus.listen}, connect={config.bus.connect}): {exc}"
            ) from exc
        self._bcc = zenoh.CongestionControl.BLOCK
        alive_key = topics.alive_pattern(self.ns)
        self._alive_sub = _Sub(
            alive_key,
            self._session.liveliness().declare_subscriber(
                alive_key, history=True, handler=zenoh.handlers.FifoChannel(4096)
            ),
            each_sample(self._on_liveliness_sample),
        )
        self._heartbeat: threading.Thread | None = None
        if config.heartbeat_s > 0:
            self._heartbeat = threading.Thread(target=self._beat, name="heartbeat", daemon=True)
            self._heartbeat.start()
        atexit.register(self.close)

    # --- lifecycle -----------------------------------------------------------------------

    def __enter__(self) -> Node:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def session(self) -> Any:
        """The underlying `zenoh.Session`, for raw use next to the typed API (benchmarks)."""
        return self._session

    def announce(self) -> None:
        """Declare this node's liveliness token (idempotent).

        `serve()` calls it after its request subscriber exists, so a peer that sees the token
        can already be sent requests.
        """
        if self._token is None and not self._closed:
            # Ready before the token exists: a peer that sees the token may send a request at
            # once, and one that arrived in between was refused as "starting" (seen: a role
            # resolving its model service at start-up failed on that refusal).
            self._state = "ready"
            try:
                self._token = self._session.liveliness().declare_token(
                    topics.alive(self.ns, self.role, self.instance)
                )
            except BaseException:
                self._state = "starting"
                raise

    def drain(self) -> None:
        """Stop taking new requests: they are refused as retryable `Draining` errors, and a
        requester that gets one stops choosing this instance.

        The liveliness token stays until `close()`: withdrawing it would look like death to
        requesters, which would re-send the in-flight requests elsewhere and get them
        answered twice.
        """
        self._state = "draining"

    def _withdraw(self) -> None:
        if self._token is not None:
            import zenoh

            with contextlib.suppress(zenoh.ZError):
                self._token.undeclare()
            self._token = None

    def in_flight(self) -> int:
        return self.stats.in_flight

    def stop(self) -> None:
        """Ask `run_forever()` to return (from any thread; signals are handled there)."""
        self._stop.set()

    def wait_stopped(self, timeout: float | None = None) -> bool:
        """Wait up to `timeout` s for `stop()`; True once it has been asked."""
        return self._stop.wait(timeout)

    def run_forever(self, poll: float = 0.5, exit_grace: float | None = 15.0) -> None:
        """Block until SIGINT/SIGTERM or `stop()`, then close.

        Args:
            poll: how often the wait wakes up (signals are handled between wake-ups).
            exit_grace: a process-level guarantee: if closing takes longer than this
                (in-flight handlers stuck, a Zenoh teardown hang), the process exits with
                status 3 instead of hanging. None: no watchdog (library use).
        """
        signals = stop_on_signals()
        while not signals.is_set() and not self._stop.wait(poll):
            pass
        if exit_grace is not None:
            watchdog = threading.Timer(exit_grace, _hard_exit, args=(self.instance, exit_grace))
            watchdog.daemon = True
            watchdog.start()
        self.close()

    def close(self) -> None:
        """Leave the bus: token, subscriptions, handlers (in-flight ones finish), session."""
        with self._close_lock:
            if self._closed:
                return
            self._closed = True
        self._state = "stopping"
        self._stop.set()
        self._withdraw()
        if self._heartbeat is not None and threading.current_thread() is not self._heartbeat:
            self._heartbeat.join(_JOIN_TIMEOUT_S)
        with self._sub_lock:
            subs = [*self._subs, *self._reply_subs.values()]
            self._subs.clear()
            self._reply_subs.clear()
        for sub in subs:
            sub.close()
        if self._scheduler is not None:
            self._scheduler.close()
        self._alive_sub.close()
        with self._pub_lock:
            self._publishers.clear()
        import zenoh

        with contextlib.suppress(zenoh.ZError):
            self._session.close()  # type: ignore[no-untyped-call]  # zenoh ships no annotation
        with contextlib.suppress(ValueError):
            atexit.unregister(self.close)

    # --- publish / subscribe -------------------------------------------------------------

    def _publisher(self, key: str) -> Any:
        pub = self._publishers.get(key)
        if pub is None:
            with self._pub_lock:
                pub = self._publishers.get(key)
                if pub is None:
                    # BLOCK: requests, results and logs must not be silently dropped.
                    pub = self._session.declare_publisher(key, congestion_control=self._bcc)
                    self._publishers[key] = pub
        return pub

    def publish(self, topic: Topic, msg: Message) -> None:
        """Encode and publish a message on its topic.

        Raises:
            TypeError: the message is not of the topic's type.
        """
        if not isinstance(msg, topic.type):
            raise TypeError(
                f"{type(msg).__name__} cannot be published on {topic.key!r}, "
                f"which carries {schema_name(topic.type)}"
            )
        self._publisher(topic.key).put(msgspec.json.encode(msg))
        self.stats.published += 1

    def publisher(self, topic: Topic) -> TypedPublisher:
        """A handle for publishing many messages on one topic (the fast path)."""
        return TypedPublisher(self, topic)

    def publish_raw(self, key: str, payload: bytes) -> None:
        """Publish bytes as they are (replay of a log)."""
        self._publisher(key).put(payload)
        self.stats.published += 1

    def subscribe(
        self,
        topic: Topic,
        callback: Callable[[Any], None],
        *,
        on_malformed: Callable[[bytes, DecodeError], None] | None = None,
    ) -> _Sub:
        """Deliver every message on `topic.key` (may be a wildcard) to `callback`, decoded.

        Malformed or wrong-type payloads are counted, reported as an `Event` and dropped;
        then `on_malformed`, if given, gets the payload and the error (`serve` answers a
        request it cannot decode with it).
        """
        import zenoh

        decode = msgspec.json.Decoder(topic.type).decode
        expected = schema_name(topic.type)
        stats = self.stats
        key = topic.key

        # The per-message path, one loop with no helper calls: it runs at up to ~1 M/s.
        def loop(recv: Callable[[], Any], try_recv: Callable[[], Any]) -> None:
            while True:
                try:
                    sample = try_recv()
                    if sample is None:
                        sample = recv()
                except zenoh.ZError:
                    return  # channel closed: the subscriber was undeclared
                stats.received += 1
                payload = sample.payload.to_bytes()
                try:
                    msg = decode(payload)
                except msgspec.DecodeError as exc:
                    err = DecodeError(str(sample.key_expr), expected, str(exc), len(payload))
                    self._malformed(err)
                    if on_malformed is not None:
                        try:
                            on_malformed(payload, err)
                        except Exception as hook_exc:
                            self._callback_failed(key, hook_exc)
                    continue
                try:
                    callback(msg)
                except Exception as exc:  # a bad callback must not kill the subscription thread
                    self._callback_failed(key, exc)

        return self._add_sub(key, loop)

    def subscribe_raw(
        self, key: str, callback: Callable[[str, bytes, int], None], *, poll_s: float = 0.0
    ) -> _Sub:
        """Deliver (key, payload bytes, receive time ns) of every sample on `key` untouched.

        Args:
            poll_s: 0 wakes the subscription thread per sample. A positive value drains the
                FIFO in batches at most `poll_s` apart instead, so Zenoh's receiving thread
                never has to wake this one per message (the recorder's choice: in a router
                process that thread is the one forwarding to everyone else). Nothing is
                dropped: a full FIFO makes Zenoh wait, as always.
        """
        import zenoh

        stats = self.stats
        now = time.time_ns

        def handle(sample: Any) -> None:
            stats.received += 1
            try:
                callback(str(sample.key_expr), sample.payload.to_bytes(), now())
            except Exception as exc:  # a bad callback must not kill the subscription thread
                self._callback_failed(key, exc)

        def polling(_recv: Callable[[], Any], try_recv: Callable[[], Any]) -> None:
            while True:
                try:
                    sample = try_recv()
                except zenoh.ZError:
                    return  # channel closed: the subscriber was undeclared
                if sample is None:
                    time.sleep(poll_s)
                else:
                    handle(sample)

        return self._add_sub(key, each_sample(handle) if poll_s <= 0 else polling)

    def _declare(self, key: str, loop: _Loop) -> _Sub:
        import zenoh

        zsub = self._session.declare_subscriber(key, zenoh.handlers.FifoChannel(_FIFO_CAPACITY))
        return _Sub(key, zsub, loop)

    def _add_sub(self, key: str, loop: _Loop) -> _Sub:
        sub = self._declare(key, loop)
        with self._sub_lock:
            self._subs.append(sub)
        return sub

    def _callback_failed(self, key: str, exc: Exception) -> None:
        self.stats.callback_errors += 1
        log.error("callback for %s failed", key, exc_info=exc)
        self.report("callback_error", f"callback for {key} raised {exc!r}", key=key)

    def _malformed(self, err: DecodeError) -> None:
        self.stats.dropped_malformed += 1
        log.warning("%s", err)
        self.report(
            "malformed_payload", str(err), key=err.key, expected=err.expected, size=err.size
        )

    def _foreign_reply(self, reply: Message, role: str, instance: str, asked: str) -> None:
        """A reply to a request of ours from another instance than the one asked: refused
        (`Pending`); say so once per request, for the log of the deployment."""
        h = reply.header
        self.report(
            "foreign_reply",
            f"refused a {type(reply).__name__} from {h.sender!r} on {role}/{instance}'s reply "
            f"key for {h.parent_id}, which went to {role}/{asked}",
            request=h.parent_id,
            sender=h.sender,
            key_instance=instance,
            asked=asked,
        )

    def report(
        self,
        kind: str,
        message: str,
        level: str = "warning",
        *,
        episode_id: str = "",
        **detail: Any,
    ) -> None:
        """Publish a typed `Event` on this node's event topic (nothing once it is closed);
        with `episode_id`, in that episode (its timeline in `triplebus inspect` shows it)."""
        if self._closed:
            return
        import zenoh

        header = self.header(episode_id=episode_id or None)
        try:
            self.publish(
                self._event_topic,
                Event(header=header, level=level, kind=kind, message=message, detail=detail),  # type: ignore[arg-type]
            )
        except zenoh.ZError:
            log.warning("could not publish %s event (session closing?)", kind)

    # --- liveliness ----------------------------------------------------------------------

    def _on_liveliness_sample(self, sample: Any) -> None:
        import zenoh

        try:
            _, rest = topics.parse_key(str(sample.key_expr))
        except ValueError:
            return
        if len(rest) != 3 or rest[0] != "alive":
            return
        role, instance = rest[1], rest[2]
        alive = sample.kind == zenoh.SampleKind.PUT
        self._peers.update(role, instance, alive)
        if not alive:
            lost = self._pending.fail_instance(
                role, instance, lambda: PeerLost(role, instance, "request")
            )
            if self.config.heartbeat_s > 0 or lost:  # a long-lived process's log says so
                log.warning("%s/%s left the bus%s", role, instance,
                            f" with {lost} request(s) of ours pending" if lost else "")  # fmt: skip
        elif self.config.heartbeat_s > 0:
            log.info("%s/%s is on the bus", role, instance)

    def peers(self, role: str) -> list[str]:
        """Live instances of a role (as seen through liveliness)."""
        return self._peers.peers(role)

    def wait_for_peers(self, role: str, n: int = 1, timeout: float = 10.0) -> list[str]:
        """Wait until at least `n` instances of `role` are alive (bounded); returns them."""
        return self._peers.wait(role, n, timeout)

    def on_peer(self, callback: PeerCallback) -> None:
        """Call `callback(role, instance, alive)` for every node alive now, then on every join
        and leave."""
        self._peers.add_callback(callback)

    # --- request / reply -----------------------------------------------------------------

    def serve(self, handler: Handler, concurrency: int = 1) -> None:
        """Answer requests sent to this instance; then announce the node.

        The handler's exceptions become `RpcError` replies. A re-sent request (the same
        msg_id and the same content) is answered from the reply cache, never handled twice;
        a different request under a msg_id already seen is a new request. Requests wait for
        one of `concurrency` handler threads in a queue per sender, served round-robin; one
        that finds its sender's queue or the whole queue full (`NodeConfig.max_queued_*`)
        is refused at once with a retryable `Busy` error.
        """
        if self.role not in topics.RPC:
            raise ValueError(f"role {self.role!r} serves no requests")
        rep_topic = topics.rpc_reply(self.ns, self.role, self.instance)
        replies = self._replies

        def run(req: Message, key: ReplyKey) -> None:
            reply = answer(handler, req, self.header)
            if reply is not None and not isinstance(reply, rep_topic.type):
                # A handler's bug must not leave the requester waiting for its timeout.
                log.error("handler returned a %s for %s", type(reply).__name__, rep_topic.key)
                reply = error_reply(
                    self.header(parent=req),
                    TypeError(
                        f"{type(reply).__name__} cannot be published on {rep_topic.key!r}, "
                        f"which carries {schema_name(rep_topic.type)}"
                    ),
                )
            replies.store(key, reply)
            if reply is not None and not self._closed:
                self.publish(rep_topic, reply)

        scheduler = self._scheduler = _Scheduler(
            threads=concurrency,
            per_sender=self.config.max_queued_per_sender,
            total=self.config.max_queued,
            stats=self.stats,
            name=f"{self.role}-handler",
        )

        def on_request(req: Message) -> None:
            key = ReplyCache.key(req)
            fresh, cached = replies.claim(key)
            if not fresh:
                if cached is not None:
                    self.publish(rep_topic, cached)
                return  # else the first copy is queued or running: its reply answers both
            if self._state != "ready":
                replies.release(key)
                self.publish(
                    rep_topic, draining_reply(self.header(parent=req), self.instance, self._state)
                )
                return
            refused = scheduler.submit(req.header.sender, functools.partial(run, req, key))
            if refused is not None:
                replies.release(key)
                self.publish(
                    rep_topic, busy_reply(self.header(parent=req), self._busy(req, refused))
                )

        req_topic = topics.rpc_request(self.ns, self.role, self.instance)

        def on_undecodable(payload: bytes, err: DecodeError) -> None:
            # A request of another schema version: answer it as such at once (if it has a
            # header to answer), instead of leaving its sender waiting for a timeout.
            h = envelope(payload)
            if h is None or not h.msg_id or self._closed:
                return
            header = msgspec.structs.replace(
                self.header(episode_id=h.episode_id or None), parent_id=h.msg_id
            )
            detail = f"{self.role}/{self.instance} could not decode the request: {err}"
            self.publish(rep_topic, schema_mismatch_reply(header, detail))

        self.subscribe(req_topic, on_request, on_malformed=on_undecodable)
        self.announce()

    def _busy(self, req: Message, refused: _Refusal) -> str:
        cfg = self.config
        return (
            f"request queue full: {refused.from_sender} requests from {req.header.sender!r} "
            f"waiting (bound {cfg.max_queued_per_sender} per sender), {refused.total} waiting "
            f"in all (bound {cfg.max_queued}); nothing ran: retry later or ask another instance"
        )

    def _reply_sub(self, role: str) -> None:
        with self._sub_lock:
            if role in self._reply_subs:
                return
            topic = topics.rpc_reply_pattern(self.ns, role)
            decode = msgspec.json.Decoder(topic.type).decode
            expected = schema_name(topic.type)

            def on_sample(sample: Any) -> None:
                key = str(sample.key_expr)
                payload = sample.payload.to_bytes()
                instance = key.split("/")[-2]  # rpc/<role>/<instance>/rep: where it came on
                try:
                    reply = decode(payload)
                except msgspec.DecodeError as exc:
                    err = DecodeError(key, expected, str(exc), len(payload))
                    self._malformed(err)
                    # A reply of another schema version still completes its request, with a
                    # typed error, if its header says which (bound like any reply).
                    h = envelope(payload)
                    if h is not None and h.parent_id:
                        detail = f"the reply from {role}/{instance} could not be decoded: {err}"
                        self._pending.resolve(schema_mismatch_reply(h, detail), role, instance)
                    return
                self._pending.resolve(reply, role, instance)

            self._reply_subs[role] = self._declare(topic.key, each_sample(on_sample))

    def request(
        self,
        role: str,
        msg: Message,
        *,
        timeout: float,
        instance: str | None = None,
        failover: int = 0,
        peer_wait: float = 5.0,
    ) -> Message:
        """Send a request to one instance of `role` and wait for its reply.

        Args:
            role: the serving role.
            msg: the request (its `header.msg_id` correlates the reply).
            timeout: seconds to wait for the reply of one attempt.
            instance: a specific instance; default: round-robin over live ones.
            failover: how many other instances to try when the asked one dies or drains.
            peer_wait: seconds to wait for a live instance when there is none.

        Raises:
            NoPeer: no live instance (within `peer_wait`).
            RequestTimeout: no reply within `timeout`.
            PeerLost: the instance died and no failover attempt was left.
            Busy: the instance's request queue was full; nothing ran, retry later.
            RemoteError: the instance replied with another `RpcError`.
        """
        self._reply_sub(role)
        msg = unguessable(msg)
        rid = msg.header.msg_id
        sent = False

        def send(inst: str) -> None:
            nonlocal sent
            self.publish(topics.rpc_request(self.ns, role, inst), msg)
            sent = True

        try:
            return request_loop(
                role,
                msg,
                timeout=timeout,
                instance=instance,
                failover=failover,
                pick=lambda tried: self._pick(role, tried, peer_wait),
                send=send,
                pending=self._pending,
                peers=self._peers,
                on_failover=lambda inst, why: self._failover(role, inst, why, rid),
            )
        except NoPeer:
            if not sent:
                # Its header's seq was used but nothing went out: say so, or the recorder
                # would count the number as a lost message.
                self.report(
                    "unsent",
                    f"{type(msg).__name__} {rid} was not sent: no live {role}",
                    seq=msg.header.seq,
                    msg_id=rid,
                    role=role,
                )
            raise

    def _failover(self, role: str, inst: str, why: str, rid: str) -> None:
        log.warning("%s/%s %s on request %s: trying another instance", role, inst, why, rid)
        self.report("failover", f"{role}/{inst} {why} on {rid}; trying another", "info",
                    role=role, instance=inst, request=rid)  # fmt: skip

    def _pick(self, role: str, tried: set[str], peer_wait: float) -> str:
        inst = self._peers.pick(role, tried, timeout=peer_wait)
        if inst is None:
            raise NoPeer(role, peer_wait)
        return inst

    # --- heartbeat -----------------------------------------------------------------------

    def _beat(self) -> None:
        topic = topics.status(self.ns, self.role, self.instance)
        import zenoh

        # Zenoh closes a silent link a lease after the cut, give or take its keep-alives: twice
        # the lease (and a beat) before noticing surely covers the cut.
        links = (
            _LinkWatch(self, 2 * self.config.bus.lease_ms / 1000 + self.config.heartbeat_s)
            if self.config.bus.mode == "client"
            else None
        )
        last = 0  # the seq of the last status published
        while not self._stop.wait(self.config.heartbeat_s):
            if self._state == "starting":
                continue
            s = self.stats
            try:
                # Before this status's header: a `reconnected` event takes the next number
                # and names the ones before it as possibly lost, never one after it.
                if links is not None:
                    links.check(last)
                header = self.header()
                self.publish(
                    topic,
                    Status(
                        header=header,
                        role=self.role,
                        instance=self.instance,
                        state=self._state,  # type: ignore[arg-type]
                        in_flight=s.in_flight,
                        handled=s.handled,
                        dropped=s.dropped_malformed,
                        seen=self._peers.count(but=(self.role, self.instance)),
                    ),
                )
                last = header.seq
            except zenoh.ZError:
                return
