"""`FakeBus`: the `Bus` interface in one process, for unit-testing handlers without Zenoh.

Delivery is synchronous (a publish runs matching callbacks before it returns) and every
message goes through the same JSON encode/decode as on the wire, so schema mistakes show up
here too. Key expressions match with Zenoh's `*` / `**` rules.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import msgspec
from triplebus.runtime._bus import (
    Handler,
    PeerCallback,
    PeerTable,
    Pending,
    ReplyCache,
    answer,
    draining_reply,
    header_factory,
    request_loop,
    unguessable,
)
from triplebus.runtime.errors import DecodeError, NoPeer, PeerLost
from triplebus.schemas import Event, Header, Message, schema_name, topics
from triplebus.schemas.topics import Topic

__all__ = ["FakeBus", "FakeNetwork", "key_matches"]


def key_matches(pattern: str, key: str) -> bool:
    """Zenoh key-expression match of a concrete key: `*` is one chunk, `**` any number."""

    def match(p: list[str], k: list[str]) -> bool:
        if not p:
            return not k
        if p[0] == "**":
            return any(match(p[1:], k[i:]) for i in range(len(k) + 1))
        if not k:
            return False
        return (p[0] == "*" or p[0] == k[0]) and match(p[1:], k[1:])

    return match(pattern.split("/"), key.split("/"))


class _FakeSub:
    def __init__(self, net: FakeNetwork, key: str, deliver: Callable[[str, bytes], None]) -> None:
        self.key, self.deliver, self._net = key, deliver, net

    def close(self) -> None:
        self._net._unsubscribe(self)


class FakeNetwork:
    """The shared medium of several `FakeBus` nodes. `log` keeps every (key, payload)."""

    def __init__(self) -> None:
        self._lock = threading.RLock()
        self._subs: list[_FakeSub] = []
        self._members: list[FakeBus] = []
        self._alive: list[FakeBus] = []
        self.log: list[tuple[str, bytes]] = []

    def node(self, role: str, instance: str | None = None, ns: str = "default") -> FakeBus:
        """Create a node on this network."""
        return FakeBus(role, instance=instance, ns=ns, network=self)

    def send(self, key: str, payload: bytes) -> None:
        """Deliver raw bytes to every matching subscription (also how tests inject garbage)."""
        with self._lock:
            self.log.append((key, payload))
            targets = [s for s in self._subs if key_matches(s.key, key)]
        for sub in targets:
            sub.deliver(key, payload)

    def messages(self, tp: type[Message] | None = None) -> list[Message]:
        """Every message sent so far (decoded), optionally only of one type."""
        out: list[Message] = []
        for key, payload in self.log:
            try:
                msg = msgspec.json.decode(payload, type=topics.type_for_key(key))
            except (ValueError, msgspec.DecodeError):
                continue
            if tp is None or isinstance(msg, tp):
                out.append(msg)
        return out

    def _subscribe(self, sub: _FakeSub) -> None:
        with self._lock:
            self._subs.append(sub)

    def _unsubscribe(self, sub: _FakeSub) -> None:
        with self._lock:
            if sub in self._subs:
                self._subs.remove(sub)

    def _attach(self, node: FakeBus) -> None:
        """A new node learns who is alive already (as a liveliness subscriber with history)."""
        with self._lock:
            self._members.append(node)
            alive = list(self._alive)
        for other in alive:
            node._peers.update(other.role, other.instance, True)

    def _join(self, node: FakeBus) -> None:
        with self._lock:
            self._alive.append(node)
            members = list(self._members)
        for member in members:
            member._peers.update(node.role, node.instance, True)

    def _leave(self, node: FakeBus) -> None:
        with self._lock:
            was_alive = node in self._alive
            if was_alive:
                self._alive.remove(node)
            if node in self._members:
                self._members.remove(node)
            members = list(self._members)
        if not was_alive:
            return
        for member in members:
            member._peers.update(node.role, node.instance, False)
            member._pending.fail_instance(
                node.role, node.instance, lambda: PeerLost(node.role, node.instance, "request")
            )


class FakeBus:
    """In-process stand-in for `Node` with the same methods (see `triplebus.runtime.Bus`)."""

    def __init__(
        self,
        role: str,
        *,
        instance: str | None = None,
        ns: str = "default",
        network: FakeNetwork | None = None,
    ) -> None:
        self.role, self.ns = role, ns
        self.instance = instance or f"{role}-fake"
        self.network = network or FakeNetwork()
        self.header: Callable[..., Header] = header_factory(self.instance)
        self.dropped_malformed = 0
        self._peers = PeerTable()
        self._pending = Pending(on_foreign=self._foreign_reply)
        self._replies = ReplyCache()
        self._subs: list[_FakeSub] = []
        self._reply_roles: set[str] = set()
        self._announced = False
        self._draining = False
        self._closed = False
        self.network._attach(self)

    def __enter__(self) -> FakeBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def announce(self) -> None:
        if not self._announced:
            self._announced = True
            self.network._join(self)

    def drain(self) -> None:
        self._draining = True

    def publish(self, topic: Topic, msg: Message) -> None:
        if not isinstance(msg, topic.type):
            raise TypeError(
                f"{type(msg).__name__} cannot be published on {topic.key!r}, "
                f"which carries {schema_name(topic.type)}"
            )
        self.network.send(topic.key, msgspec.json.encode(msg))

    def subscribe(self, topic: Topic, callback: Callable[[Any], None]) -> _FakeSub:
        return self._subscribe_keyed(topic, lambda _key, msg: callback(msg))

    def _subscribe_keyed(self, topic: Topic, callback: Callable[[str, Any], None]) -> _FakeSub:
        """As `subscribe`, and the callback is also given the key each message came on."""
        decode = msgspec.json.Decoder(topic.type).decode
        expected = schema_name(topic.type)

        def deliver(key: str, payload: bytes) -> None:
            try:
                msg = decode(payload)
            except msgspec.DecodeError as exc:
                self.dropped_malformed += 1
                err = DecodeError(key, expected, str(exc), len(payload))
                self.publish(
                    topics.event(self.ns, self.role, self.instance),
                    Event(
                        header=self.header(),
                        level="warning",
                        kind="malformed_payload",
                        message=str(err),
                        detail={"key": key},
                    ),
                )
                return
            callback(key, msg)

        sub = _FakeSub(self.network, topic.key, deliver)
        self.network._subscribe(sub)
        self._subs.append(sub)
        return sub

    def _foreign_reply(self, reply: Message, role: str, instance: str, asked: str) -> None:
        # As `Node._foreign_reply`: one event per request.
        h = reply.header
        self.publish(
            topics.event(self.ns, self.role, self.instance),
            Event(
                header=self.header(),
                level="warning",
                kind="foreign_reply",
                message=f"refused a {type(reply).__name__} from {h.sender!r} on "
                f"{role}/{instance}'s reply key for {h.parent_id}, which went to {role}/{asked}",
                detail={"request": h.parent_id, "sender": h.sender, "key_instance": instance},
            ),
        )

    def serve(self, handler: Handler, concurrency: int = 1) -> None:
        rep_topic = topics.rpc_reply(self.ns, self.role, self.instance)

        # As `Node.serve`, but synchronous: no queue, so never `Busy`.
        def on_request(req: Message) -> None:
            key = ReplyCache.key(req)
            fresh, cached = self._replies.claim(key)
            if not fresh:
                if cached is not None:
                    self.publish(rep_topic, cached)
                return
            if self._draining:
                self._replies.release(key)
                self.publish(
                    rep_topic, draining_reply(self.header(parent=req), self.instance, "draining")
                )
                return
            reply = answer(handler, req, self.header)
            self._replies.store(key, reply)
            if reply is not None:
                self.publish(rep_topic, reply)

        self.subscribe(topics.rpc_request(self.ns, self.role, self.instance), on_request)
        self.announce()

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
        if role not in self._reply_roles:
            self._reply_roles.add(role)

            def resolve(key: str, reply: Message, role: str = role) -> None:
                # As `Node`: bound to the instance whose reply key it came on.
                self._pending.resolve(reply, role, key.split("/")[-2])

            self._subscribe_keyed(topics.rpc_reply_pattern(self.ns, role), resolve)

        msg = unguessable(msg)

        def pick(tried: set[str]) -> str:
            inst = self._peers.pick(role, tried)
            if inst is None:
                raise NoPeer(role, 0.0)  # no waiting in-process: peers are known at once
            return inst

        return request_loop(
            role,
            msg,
            timeout=timeout,
            instance=instance,
            failover=failover,
            pick=pick,
            send=lambda inst: self.publish(topics.rpc_request(self.ns, role, inst), msg),
            pending=self._pending,
            peers=self._peers,
        )

    def peers(self, role: str) -> list[str]:
        return self._peers.peers(role)

    def wait_for_peers(self, role: str, n: int = 1, timeout: float = 10.0) -> list[str]:
        return self._peers.wait(role, n, timeout)

    def on_peer(self, callback: PeerCallback) -> None:
        self._peers.add_callback(callback)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for sub in self._subs:
            sub.close()
        self.network._leave(self)
