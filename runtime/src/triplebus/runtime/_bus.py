"""What a role or service sees of the bus: the `Bus` protocol shared by `Node` and `FakeBus`,
and the bookkeeping both need (headers, request correlation, peer tables, reply cache).
"""

from __future__ import annotations

import hashlib
import itertools
import logging
import secrets
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from typing import Any, Protocol

import msgspec
from triplebus.schemas import Header, LLMUsage, Message, RpcError
from triplebus.schemas.topics import Topic

__all__ = [
    "Bus",
    "Handler",
    "PeerCallback",
    "PeerTable",
    "Subscription",
]

log = logging.getLogger("triplebus.bus")

Handler = Callable[[Any], Message | None]
"""A request handler: typed request in, typed reply out (None: no reply)."""

PeerCallback = Callable[[str, str, bool], None]
"""Called with (role, instance, alive) when a node joins or leaves."""


class Subscription(Protocol):
    def close(self) -> None: ...


class Bus(Protocol):
    """The interface of `Node` (real Zenoh) and `FakeBus` (in-process, for unit tests)."""

    ns: str
    role: str
    instance: str

    def header(self, parent: Message | None = None, episode_id: str | None = None) -> Header: ...

    def publish(self, topic: Topic, msg: Message) -> None: ...

    def subscribe(self, topic: Topic, callback: Callable[[Any], None]) -> Subscription: ...

    def serve(self, handler: Handler, concurrency: int = 1) -> None: ...

    def request(
        self,
        role: str,
        msg: Message,
        *,
        timeout: float,
        instance: str | None = None,
        failover: int = 0,
        peer_wait: float = 5.0,
    ) -> Message: ...

    def peers(self, role: str) -> list[str]: ...

    def wait_for_peers(self, role: str, n: int = 1, timeout: float = 10.0) -> list[str]: ...

    def on_peer(self, callback: PeerCallback) -> None: ...

    def close(self) -> None: ...


def header_factory(sender: str) -> Callable[..., Header]:
    """A function that builds headers cheaply: `msg_id` = `<sender>/<seq>`, no uuid per message.

    It runs once per published message, so it avoids everything avoidable: one counter, one
    string concatenation, one struct, and only the fields that differ from their defaults
    passed by keyword (each keyword costs msgspec a lookup). It is a closure rather than an
    object with `__call__`, whose calls go through a bound-method lookup: 0.32 -> 0.27 µs.
    """
    prefix = sender + "/"
    counter = itertools.count(1)  # next() on a count is atomic under the GIL

    def header(
        parent: Message | None = None,
        episode_id: str | None = None,
        _header: type[Header] = Header,
        _now: Callable[[], int] = time.time_ns,
        _next: Callable[[itertools.count[int]], int] = next,
        _str: type[str] = str,
    ) -> Header:
        seq = _next(counter)
        if parent is None:
            if not episode_id:
                return _header(msg_id=prefix + _str(seq), sender=sender, sent_ns=_now(), seq=seq)
            return _header(
                msg_id=prefix + _str(seq),
                episode_id=episode_id,
                sender=sender,
                sent_ns=_now(),
                seq=seq,
            )
        ph = parent.header
        return _header(
            msg_id=prefix + _str(seq),
            episode_id=ph.episode_id if episode_id is None else episode_id,
            parent_id=ph.msg_id,
            sender=sender,
            sent_ns=_now(),
            seq=seq,
        )

    return header


class PeerTable:
    """Live instances per role, fed by liveliness events; thread-safe."""

    def __init__(self) -> None:
        self._lock = threading.Condition()
        self._alive: dict[str, dict[str, None]] = {}
        self._draining: set[tuple[str, str]] = set()
        self._callbacks: list[PeerCallback] = []
        self._rr = itertools.count()

    def update(self, role: str, instance: str, alive: bool) -> bool:
        """Record a join/leave; returns True when it changed the table."""
        with self._lock:
            insts = self._alive.setdefault(role, {})
            changed = (instance in insts) != alive
            if alive:
                insts[instance] = None
            else:
                insts.pop(instance, None)
                self._draining.discard((role, instance))
            self._lock.notify_all()
            callbacks = list(self._callbacks)
        if changed:
            for cb in callbacks:
                cb(role, instance, alive)
        return changed

    def add_callback(self, cb: PeerCallback) -> None:
        """Register `cb` and call it at once for every instance already alive, so a late
        subscriber sees the same joins as an early one."""
        with self._lock:
            self._callbacks.append(cb)
            current = [(r, i) for r, insts in self._alive.items() for i in insts]
        for role, inst in current:
            cb(role, inst, True)

    def peers(self, role: str) -> list[str]:
        with self._lock:
            return list(self._alive.get(role, ()))

    def count(self, but: tuple[str, str] | None = None) -> int:
        """Live instances of all roles, not counting `but` (role, instance)."""
        with self._lock:
            n = sum(len(v) for v in self._alive.values())
            return n - (but is not None and but[1] in self._alive.get(but[0], ()))

    def is_alive(self, role: str, instance: str) -> bool:
        with self._lock:
            return instance in self._alive.get(role, ())

    def wait(self, role: str, n: int, timeout: float) -> list[str]:
        deadline = time.monotonic() + timeout
        with self._lock:
            while len(self._alive.get(role, ())) < n:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._lock.wait(left)
            return list(self._alive.get(role, ()))

    def mark_draining(self, role: str, instance: str) -> None:
        """The instance refused a request as draining: pick it no more until it leaves."""
        with self._lock:
            if instance in self._alive.get(role, ()):
                self._draining.add((role, instance))

    def _pick_locked(self, role: str, exclude: set[str]) -> str | None:
        candidates = [
            i
            for i in self._alive.get(role, ())
            if i not in exclude and (role, i) not in self._draining
        ]
        if not candidates:
            return None
        return candidates[next(self._rr) % len(candidates)]

    def pick(self, role: str, exclude: set[str], timeout: float = 0.0) -> str | None:
        """Round-robin over live instances not in `exclude` and not draining; waits up to
        `timeout` for one to appear."""
        deadline = time.monotonic() + timeout
        with self._lock:
            while True:
                inst = self._pick_locked(role, exclude)
                left = deadline - time.monotonic()
                if inst is not None or left <= 0:
                    return inst
                self._lock.wait(left)


class Pending:
    """Requests awaiting replies, by request msg_id, each bound to the instance it went to.

    A reply completes a request only when it answers that request (`parent_id`), arrived on
    the reply key of the instance the request was sent to, and names that instance as its
    sender. A reply from anyone else, even one carrying the right id, is refused and leaves
    the request waiting for its own (`foreign` counts them; the first one per request is
    logged and handed to `on_foreign(reply, role, instance, asked_instance)`). On a bus with
    access control the key is what the router vouches for: only the role's identity may
    publish on `rpc/<role>/*/rep` (see `triplebus.runtime.access`).
    """

    def __init__(self, on_foreign: Callable[[Message, str, str, str], None] | None = None) -> None:
        self._lock = threading.Lock()
        self._by_id: dict[str, tuple[str, str, Future[Message]]] = {}
        self._flagged: set[str] = set()
        self._on_foreign = on_foreign
        self.foreign = 0

    def add(self, msg_id: str, role: str, instance: str) -> Future[Message]:
        fut: Future[Message] = Future()
        with self._lock:
            self._by_id[msg_id] = (role, instance, fut)
        return fut

    def discard(self, msg_id: str) -> None:
        with self._lock:
            self._by_id.pop(msg_id, None)
            self._flagged.discard(msg_id)

    def resolve(self, reply: Message, role: str, instance: str) -> bool:
        """Complete the request `reply` answers, if `instance` of `role` (the reply key it
        came on) is where that request went and the reply's sender; False otherwise (nobody
        here asked, or the reply is foreign)."""
        rid = reply.header.parent_id
        with self._lock:
            entry = self._by_id.get(rid)
            if entry is None:
                return False
            if (entry[0], entry[1]) == (role, instance) and reply.header.sender == instance:
                del self._by_id[rid]
                self._flagged.discard(rid)
                first = None
            else:
                self.foreign += 1
                first = rid not in self._flagged
                self._flagged.add(rid)
        if first is None:
            fut = entry[2]
            if not fut.done():
                fut.set_result(reply)
            return True
        if first:
            log.warning(
                "refused a %s from %r on %s/%s's reply key for request %s, which went to %s/%s",
                type(reply).__name__,
                reply.header.sender,
                role,
                instance,
                rid,
                entry[0],
                entry[1],
            )
            if self._on_foreign is not None:
                self._on_foreign(reply, role, instance, entry[1])
        return False

    def fail_instance(self, role: str, instance: str, exc_factory: Callable[[], Exception]) -> int:
        """Fail every request waiting on an instance that just died."""
        with self._lock:
            dead = [k for k, (r, i, _) in self._by_id.items() if r == role and i == instance]
            entries = [self._by_id.pop(k) for k in dead]
            self._flagged.difference_update(dead)
        for _, _, fut in entries:
            if not fut.done():
                fut.set_exception(exc_factory())
        return len(entries)


ReplyKey = tuple[str, bytes]
"""What the reply cache knows a request by: its msg_id and a digest of its content."""


class ReplyCache:
    """Remembers recent requests so a re-sent request is answered once, not handled twice.

    A request is known by its msg_id *and* a digest of its content. A msg_id alone is
    `<sender>/<seq>` and can be guessed: a request sent first under a victim's future id
    would otherwise fill the entry the victim's own request is answered from. With the digest,
    a genuine re-send (the same message object, hence the same encoding) still hits the
    cache, while a different request under the same id is a new request with an entry of its
    own, which can neither answer nor evict the other's (only the oldest entries are evicted).
    """

    def __init__(self, size: int = 1024) -> None:
        self._lock = threading.Lock()
        self._size = size
        # An entry is None while its request is queued or running.
        self._seen: OrderedDict[ReplyKey, Message | None] = OrderedDict()

    @staticmethod
    def key(req: Message) -> ReplyKey:
        """The request's cache key. Costs an encode and a hash per request received, which
        only the serving side pays: publishing is untouched."""
        digest = hashlib.blake2b(msgspec.json.encode(req), digest_size=16).digest()
        return req.header.msg_id, digest

    def claim(self, key: ReplyKey) -> tuple[bool, Message | None]:
        """(True, None) if the request is new and now ours; else (False, cached reply or None
        while the first copy is still being handled)."""
        with self._lock:
            if key in self._seen:
                return False, self._seen[key]
            self._seen[key] = None
            while len(self._seen) > self._size:
                self._seen.popitem(last=False)
            return True, None

    def store(self, key: ReplyKey, reply: Message | None) -> None:
        with self._lock:
            if key in self._seen:
                self._seen[key] = reply

    def release(self, key: ReplyKey) -> None:
        """Forget a claim whose request was refused unhandled (busy, draining): a re-send of
        it is then considered afresh instead of being ignored as a duplicate."""
        with self._lock:
            if key in self._seen and self._seen[key] is None:
                del self._seen[key]


_REQUEST_KEY = secrets.token_bytes(16)


def unguessable(msg: Message) -> Message:
    """The request with a suffix on its msg_id: `<sender>/<seq>.<16 hex digits>`.

    Ordinary ids are `<sender>/<seq>` (cheap, and predictable). A request's id also names the
    reply the requester will accept, so a predictable one lets another client send a request
    under a victim's next id, before the victim does, and have its reply taken for the
    victim's. The suffix is a keyed hash of the request under a key this process never shows,
    so nobody can know the id before the request is sent; and the same request sent again (a
    re-send) keeps its id, so a server still answers it once. A client that can read the
    victim's request as it goes out could still race a reply of its own: on a bus without
    authenticated peers anyone may publish a reply, which only the bus's access control
    (issue 16's identities and ACL) can stop. Requests pay for it (one
    encoding and one hash), published messages do not.
    """
    h = msg.header
    tag = hashlib.blake2b(msgspec.json.encode(msg), key=_REQUEST_KEY, digest_size=8).hexdigest()
    return msgspec.structs.replace(
        msg, header=msgspec.structs.replace(h, msg_id=f"{h.msg_id}.{tag}")
    )


def request_loop(
    role: str,
    msg: Message,
    *,
    timeout: float,
    instance: str | None,
    failover: int,
    pick: Callable[[set[str]], str],
    send: Callable[[str], None],
    pending: Pending,
    peers: PeerTable,
    on_failover: Callable[[str, str], None] = lambda inst, why: None,
) -> Message:
    """Request/reply with failover, shared by `Node` and `FakeBus`.

    `pick(tried)` chooses a live instance (raising `NoPeer`), `send(inst)` publishes the
    request. A death (`PeerLost`) or a `Draining` refusal moves on to another instance while
    `failover` allows; a draining instance is remembered and not picked again. A `Busy`
    refusal (the instance's queue was full) moves on to another live instance likewise, and is
    raised as `Busy` for the caller to retry later when there is none.
    """
    from triplebus.runtime.errors import (
        Busy,
        PeerLost,
        RemoteError,
        RequestTimeout,
        SchemaMismatch,
    )

    rid = msg.header.msg_id
    tried: set[str] = set()
    attempt = 0
    while True:
        inst = instance or pick(tried)
        fut = pending.add(rid, role, inst)
        if instance is None and not peers.is_alive(role, inst):
            # It left between the pick and now: its death event may already be gone.
            pending.discard(rid)
            tried.add(inst)
            continue
        send(inst)
        try:
            reply = fut.result(timeout)
        except FutureTimeout:
            pending.discard(rid)
            raise RequestTimeout(role, inst, type(msg).__name__, timeout) from None
        except PeerLost:
            tried.add(inst)
            if instance is not None or attempt >= failover:
                raise PeerLost(role, inst, type(msg).__name__) from None
            attempt += 1
            on_failover(inst, "died")
            continue
        if isinstance(reply, RpcError):
            if reply.error_kind == "Draining":
                peers.mark_draining(role, inst)
                if instance is None and attempt < failover:
                    tried.add(inst)
                    attempt += 1
                    on_failover(inst, "is draining")
                    continue
            if reply.error_kind == "Busy":
                # Nothing ran there: another live instance may take it, while failover allows.
                others = set(peers.peers(role)) - tried - {inst}
                if instance is None and attempt < failover and others:
                    tried.add(inst)
                    attempt += 1
                    on_failover(inst, "is busy")
                    continue
                raise Busy(role, inst, reply.message)
            if reply.error_kind == "SchemaMismatch":
                raise SchemaMismatch(role, inst, reply.message)
            raise RemoteError(
                role, inst, reply.error_kind, reply.message, reply.retryable, reply.llm_usage
            )
        return reply


def answer(handler: Handler, req: Message, header: Callable[..., Header]) -> Message | None:
    """Run a request handler the way every bus does: an exception becomes a typed
    `RpcError` reply, and the reply always names the request as its parent."""
    try:
        reply = handler(req)
    except Exception as exc:  # every failure becomes a typed reply; the server lives on
        log.exception("handler failed on %s", type(req).__name__)
        reply = error_reply(header(parent=req), exc)
    rid = req.header.msg_id
    if reply is not None and reply.header.parent_id != rid:
        reply = msgspec.structs.replace(
            reply, header=msgspec.structs.replace(reply.header, parent_id=rid)
        )
    return reply


class _Envelope(msgspec.Struct):
    """Only the header of a message of any type (other fields are ignored)."""

    header: Header


def envelope(payload: bytes) -> Header | None:
    """The header of a payload that did not decode as its key's type, if it has one: enough
    to answer (or complete) the request it belongs to with a typed error."""
    try:
        return msgspec.json.decode(payload, type=_Envelope).header
    except msgspec.DecodeError:
        return None


def schema_mismatch_reply(header: Header, detail: str) -> RpcError:
    """The refusal of a request that did not decode as the request type of its key."""
    return RpcError(header=header, error_kind="SchemaMismatch", message=detail, retryable=False)


def busy_reply(header: Header, message: str) -> RpcError:
    """The retryable refusal of an instance whose request queue is full."""
    return RpcError(header=header, error_kind="Busy", message=message, retryable=True)


def draining_reply(header: Header, instance: str, state: str) -> RpcError:
    """The retryable refusal of an instance that takes no new requests."""
    return RpcError(
        header=header,
        error_kind="Draining",
        message=f"{instance} is {state} and takes no new requests",
        retryable=True,
    )


def error_reply(header: Header, exc: BaseException) -> RpcError:
    """The typed reply for a handler that raised, with the model calls the error says it
    cost (an `LLMError`'s `usage`)."""
    from triplebus.runtime.errors import TriplebusError

    usage = getattr(exc, "usage", None)
    return RpcError(
        header=header,
        error_kind=type(exc).__name__,
        message=str(exc) or repr(exc),
        retryable=not isinstance(exc, TriplebusError | ValueError | TypeError),
        llm_usage=usage if isinstance(usage, LLMUsage) and usage.calls else None,
    )
