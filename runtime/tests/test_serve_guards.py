"""What `serve` does with requests it did not expect: a guessed msg_id, a re-send, a flood.

Real Zenoh between nodes of this process on loopback (the same `Node` code a process runs),
plus the same reply-cache behaviour on `FakeBus`. No timed assertions: orders and counts,
and bounded waits on conditions.
"""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack
from typing import Any

import msgspec
import pytest
from triplebus.runtime import (
    BusConfig,
    Busy,
    FakeNetwork,
    Node,
    NodeConfig,
    RemoteError,
    SchemaMismatch,
)
from triplebus.runtime._bus import ReplyCache, busy_reply, unguessable
from triplebus.schemas import (
    ExecuteRequest,
    ExecuteResult,
    Header,
    Message,
    RpcError,
    SolveResult,
    topics,
)

NS = "guards"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait(pred: Callable[[], bool], what: str, timeout: float = 15.0) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, f"not within {timeout} s: {what}"
        time.sleep(0.005)


class Recorder:
    """A sim handler that records what it ran, in order, and answers with the request's own
    code (`api_calls`), so a reply shows which request it was computed from. Code "block"
    waits until `gate` is set."""

    def __init__(self, node: Any) -> None:
        self.node = node
        self.gate = threading.Event()
        self.started = threading.Event()
        self.ran: list[tuple[str, str]] = []
        self._cond = threading.Condition()

    def __call__(self, req: Message) -> Message:
        assert isinstance(req, ExecuteRequest)
        if req.code == "block":
            self.started.set()
            assert self.gate.wait(30), "the test never opened the gate"
        with self._cond:
            self.ran.append((req.header.sender, req.code))
            self._cond.notify_all()
        return ExecuteResult(
            header=self.node.header(parent=req),
            ok=True,
            api_calls=[req.code],
            worker=self.node.instance,
        )

    def codes(self) -> list[str]:
        with self._cond:
            return [code for _, code in self.ran]

    def wait_ran(self, n: int, timeout: float = 15.0) -> list[str]:
        with self._cond:
            assert self._cond.wait_for(lambda: len(self.ran) >= n, timeout), self.ran
            return [code for _, code in self.ran]


Open = Callable[..., Node]


@pytest.fixture
def open_node() -> Iterator[Open]:
    """Opens nodes on one loopback hub: the first listens, the others connect to it."""
    port = _free_port()
    stack = ExitStack()
    opened: list[Node] = []

    def node(role: str, instance: str, **config: Any) -> Node:
        bus = (
            BusConfig(listen=[f"tcp/127.0.0.1:{port}"], connect=[])
            if not opened
            else BusConfig(connect=[f"tcp/127.0.0.1:{port}"])
        )
        n = stack.enter_context(
            Node(NodeConfig(role=role, instance=instance, ns=NS, bus=bus, heartbeat_s=0, **config))
        )
        opened.append(n)
        return n

    with stack:
        yield node


def _serve(open_node: Open, *clients: str, **config: Any) -> tuple[Node, Recorder, list[Node]]:
    """A sim node `s1` serving a `Recorder` on one handler thread, and client nodes that
    already see it."""
    server = open_node("sim", "s1", **config)
    handler = Recorder(server)
    server.serve(handler, concurrency=1)
    nodes = [open_node("cli", name) for name in clients]
    for n in nodes:
        assert n.wait_for_peers("sim", 1, 15) == ["s1"]
    return server, handler, nodes


REQ = topics.rpc_request(NS, "sim", "s1")


def _forged(msg_id: str, code: str) -> ExecuteRequest:
    """A request under someone else's msg_id, claiming to be them too."""
    sender, _, seq = msg_id.rpartition("/")
    number = int(seq.partition(".")[0])
    header = Header(msg_id=msg_id, sender=sender, sent_ns=time.time_ns(), seq=number)
    return ExecuteRequest(header=header, code=code)


# --- the reply cache ---------------------------------------------------------------------


def test_the_cache_key_is_the_id_and_the_content() -> None:
    req = ExecuteRequest(header=Header(msg_id="c/7", sender="c", sent_ns=1, seq=7), code="x")
    copy = msgspec.json.decode(msgspec.json.encode(req), type=ExecuteRequest)
    assert ReplyCache.key(copy) == ReplyCache.key(req)  # a re-send as it travels
    other = msgspec.structs.replace(req, code="y")
    assert ReplyCache.key(other)[0] == "c/7" and ReplyCache.key(other) != ReplyCache.key(req)


def test_a_released_claim_is_claimable_again_but_a_stored_reply_stays() -> None:
    cache = ReplyCache()
    req = ExecuteRequest(header=Header(msg_id="c/1", sender="c", sent_ns=1, seq=1), code="x")
    key = ReplyCache.key(req)
    assert cache.claim(key) == (True, None)
    assert cache.claim(key) == (False, None)  # still being handled: the duplicate waits
    cache.release(key)  # refused unhandled (busy, draining)
    assert cache.claim(key) == (True, None)
    reply = ExecuteResult(header=Header(msg_id="s/1", sender="s", sent_ns=1, seq=1), ok=True)
    cache.store(key, reply)
    cache.release(key)  # a stored reply is not forgotten
    assert cache.claim(key) == (False, reply)


def test_fake_bus_a_guessed_id_gets_its_own_reply_not_the_victims() -> None:
    net = FakeNetwork()
    sim, victim, attacker = net.node("sim", "s1"), net.node("cli", "victim"), net.node("cli", "x")
    handler = Recorder(sim)
    sim.serve(handler)
    mine = ExecuteRequest(header=victim.header(), code="mine")
    stolen = attacker.request("sim", _forged(mine.header.msg_id, "evil"), timeout=1)
    assert isinstance(stolen, ExecuteResult) and stolen.api_calls == ["evil"]
    reply = victim.request("sim", mine, timeout=1)
    assert isinstance(reply, ExecuteResult) and reply.api_calls == ["mine"]
    again = victim.request("sim", mine, timeout=1)  # a genuine re-send: from the cache
    assert again == reply and handler.codes() == ["evil", "mine"]


# --- the guessed-id attack and re-sends over Zenoh ---------------------------------------


def test_a_request_sent_first_under_the_victims_next_id_does_not_answer_the_victim(
    open_node: Open,
) -> None:
    _, handler, (victim, attacker) = _serve(open_node, "victim", "attacker")
    seen = victim.request("sim", ExecuteRequest(header=victim.header(), code="first"), timeout=15)
    # The attacker saw "victim/1.<suffix>" go by and guesses the next id as best it can.
    sender, _, seq = seen.header.parent_id.rpartition("/")
    guess = f"{sender}/{int(seq.partition('.')[0]) + 1}"
    stolen = attacker.request("sim", _forged(guess, "evil"), timeout=15)
    assert isinstance(stolen, ExecuteResult) and stolen.api_calls == ["evil"]
    mine = ExecuteRequest(header=victim.header(), code="mine")
    assert mine.header.msg_id == guess
    reply = victim.request("sim", mine, timeout=15)
    # Computed from the victim's own request: its code ran.
    assert isinstance(reply, ExecuteResult) and reply.api_calls == ["mine"]
    assert handler.codes() == ["first", "evil", "mine"]


def test_a_forged_reply_race_cannot_answer_the_victim(open_node: Open) -> None:
    """The race the content-bound cache alone leaves open: the attacker's request under the
    victim's next plain id runs first, and its reply (parent = that id) is published while the
    victim is still waiting. The victim's request went out under an unguessable id, so the
    reply is not the one it waits for."""
    _, handler, (victim, attacker) = _serve(open_node, "victim", "attacker")
    victim.request("sim", ExecuteRequest(header=victim.header(), code="first"), timeout=15)
    attacker.publish(REQ, ExecuteRequest(header=attacker.header(), code="block"))
    assert handler.started.wait(15)  # the one handler thread is held: both requests queue
    mine = ExecuteRequest(header=victim.header(), code="mine")
    attacker.publish(REQ, _forged(mine.header.msg_id, "evil"))  # the best guess there is
    got: list[Message] = []
    asking = threading.Thread(target=lambda: got.append(victim.request("sim", mine, timeout=30)))
    asking.start()
    _wait(lambda: handler.node.in_flight() == 3, "block, evil and mine in the server")
    handler.gate.set()
    asking.join(30)
    assert handler.wait_ran(4) == ["first", "block", "evil", "mine"]
    (reply,) = got
    assert isinstance(reply, ExecuteResult) and reply.api_calls == ["mine"]


def test_a_request_under_a_used_id_neither_replaces_nor_evicts_the_cached_reply(
    open_node: Open,
) -> None:
    _, handler, (victim, attacker) = _serve(open_node, "victim", "attacker")
    mine = ExecuteRequest(header=victim.header(), code="mine")
    reply = victim.request("sim", mine, timeout=15)
    other = attacker.request("sim", _forged(mine.header.msg_id, "evil"), timeout=15)
    assert isinstance(other, ExecuteResult) and other.api_calls == ["evil"]
    again = victim.request("sim", mine, timeout=15)  # the victim re-sends: its own reply
    assert again == reply and isinstance(again, ExecuteResult) and again.api_calls == ["mine"]
    assert handler.codes() == ["mine", "evil"]


def test_a_genuine_re_send_is_not_executed_twice(open_node: Open) -> None:
    _, handler, (cli,) = _serve(open_node, "c")
    req = ExecuteRequest(header=cli.header(), code="once")
    first = cli.request("sim", req, timeout=15)
    assert cli.request("sim", req, timeout=15) == first
    # A re-send while the first copy still runs is not queued again: the one reply answers.
    slow = ExecuteRequest(header=cli.header(), code="block")
    got: list[Message] = []
    asking = threading.Thread(target=lambda: got.append(cli.request("sim", slow, timeout=30)))
    asking.start()
    assert handler.started.wait(15)
    cli.publish(REQ, unguessable(slow))  # the very message request() sent: same id, same bytes
    handler.gate.set()
    asking.join(30)
    assert len(got) == 1 and isinstance(got[0], ExecuteResult)
    assert handler.codes() == ["once", "block"]


# --- the bounded, fair queue -------------------------------------------------------------


def test_another_senders_request_overtakes_a_backlog(open_node: Open) -> None:
    """One thread, blocked; 30 requests of `a` wait, then one of `b`: `b` is served after
    at most one of `a`'s, not after all 30."""
    server, handler, (a, b) = _serve(open_node, "a", "b", max_queued_per_sender=32)
    a.publish(REQ, ExecuteRequest(header=a.header(), code="block"))
    assert handler.started.wait(15)
    backlog = [f"a{i}" for i in range(30)]
    for code in backlog:
        a.publish(REQ, ExecuteRequest(header=a.header(), code=code))
    _wait(lambda: server.in_flight() == 31, "a's 30 requests queued behind the blocked one")
    b.publish(REQ, ExecuteRequest(header=b.header(), code="b"))
    _wait(lambda: server.in_flight() == 32, "b's request queued")
    handler.gate.set()
    order = handler.wait_ran(32)
    assert order.index("b") <= 2, order  # the running one, at most one of a's, then b
    assert order == ["block", "a0", "b", *backlog[1:]]  # round-robin, FIFO per sender
    _wait(lambda: server.in_flight() == 0, "in_flight back to 0")
    assert server.stats.handled == 32


def test_overflow_is_refused_at_once_as_busy_and_the_node_keeps_serving(open_node: Open) -> None:
    server, handler, (a, b) = _serve(open_node, "a", "b", max_queued=3, max_queued_per_sender=2)
    a.publish(REQ, ExecuteRequest(header=a.header(), code="block"))
    assert handler.started.wait(15)
    a.publish(REQ, ExecuteRequest(header=a.header(), code="a1"))
    a.publish(REQ, ExecuteRequest(header=a.header(), code="a2"))
    _wait(lambda: server.in_flight() == 3, "a1 and a2 queued")
    refused = ExecuteRequest(header=a.header(), code="a3")
    with pytest.raises(Busy) as err:
        a.request("sim", refused, timeout=15)
    assert not handler.gate.is_set()  # answered while the handler was still blocked
    busy = err.value
    assert isinstance(busy, RemoteError) and busy.retryable and busy.error_kind == "Busy"
    assert busy.remote_message.startswith("request queue full: 2 requests from 'a' waiting")
    assert "(bound 2 per sender), 2 waiting in all (bound 3)" in busy.remote_message
    assert "retry later" in busy.remote_message
    # Another sender still has room in the total, once; then the total bound refuses it.
    b.publish(REQ, ExecuteRequest(header=b.header(), code="b1"))
    _wait(lambda: server.in_flight() == 4, "b1 queued")
    with pytest.raises(Busy, match=r"1 requests from 'b' waiting .* 3 waiting in all \(bound 3\)"):
        b.request("sim", ExecuteRequest(header=b.header(), code="b2"), timeout=15)
    handler.gate.set()
    assert handler.wait_ran(4) == ["block", "a1", "b1", "a2"]
    _wait(lambda: server.in_flight() == 0, "in_flight back to 0")
    # Nothing ran for the refused request: sent again as it was, it is handled now.
    again = a.request("sim", refused, timeout=15)
    assert isinstance(again, ExecuteResult) and again.api_calls == ["a3"]
    assert handler.codes() == ["block", "a1", "b1", "a2", "a3"]


def test_a_drained_node_answers_what_it_had_queued_and_counts_it_in_flight(
    open_node: Open,
) -> None:
    server, handler, (cli,) = _serve(open_node, "c")
    replies: list[Message] = []

    def ask(code: str) -> None:
        replies.append(
            cli.request("sim", ExecuteRequest(header=cli.header(), code=code), timeout=30)
        )

    askers = [threading.Thread(target=ask, args=(code,)) for code in ("block", "q1", "q2")]
    askers[0].start()
    assert handler.started.wait(15)
    for t in askers[1:]:
        t.start()
    _wait(lambda: server.in_flight() == 3, "two requests queued behind the blocked one")
    server.drain()
    with pytest.raises(RemoteError) as err:
        cli.request("sim", ExecuteRequest(header=cli.header(), code="late"), timeout=15)
    assert err.value.error_kind == "Draining" and not isinstance(err.value, Busy)
    assert server.in_flight() == 3  # queued requests count: a drain waits for them
    handler.gate.set()
    for t in askers:
        t.join(30)
    _wait(lambda: server.in_flight() == 0, "in_flight back to 0")
    assert sorted(r.api_calls[0] for r in replies if isinstance(r, ExecuteResult)) == [
        "block",
        "q1",
        "q2",
    ]
    assert sorted(handler.codes()) == ["block", "q1", "q2"]


def test_a_busy_instance_hands_the_request_to_another_while_failover_allows() -> None:
    net = FakeNetwork()
    busy, free = net.node("sim", "s1"), net.node("sim", "s2")
    busy.serve(lambda req: busy_reply(busy.header(parent=req), "queue full: 64 waiting"))
    handler = Recorder(free)
    free.serve(handler)
    cli = net.node("cli", "c")
    got = [cli.request("sim", ExecuteRequest(header=cli.header(), code=f"x{i}"), timeout=1,
                       failover=1) for i in range(4)]  # fmt: skip
    # round-robin sends some to s1 first: each of those was taken by s2 instead
    assert all(isinstance(r, ExecuteResult) and r.worker == "s2" for r in got)
    assert handler.codes() == ["x0", "x1", "x2", "x3"]
    with pytest.raises(Busy):  # no failover left: the refusal reaches the caller
        for i in range(4):
            cli.request("sim", ExecuteRequest(header=cli.header(), code=f"y{i}"), timeout=1)


def test_a_node_takes_requests_before_its_token_can_be_seen(open_node: Open) -> None:
    """A peer may send a request the moment it sees the liveliness token; one sent between
    the token and the node's switch to ready was refused as "starting" (a role resolving
    its model service at start-up failed on that). The state is checked at the instant the
    token is declared, which a peer can never precede."""
    server = open_node("sim", "s1")
    states: list[str] = []
    real = server._session

    class Liveliness:
        def __init__(self, inner: Any) -> None:
            self._inner = inner

        def declare_token(self, key: str) -> Any:
            states.append(server._state)
            return self._inner.declare_token(key)

        def __getattr__(self, name: str) -> Any:
            return getattr(self._inner, name)

    class Session:
        def liveliness(self) -> Liveliness:
            return Liveliness(real.liveliness())

        def __getattr__(self, name: str) -> Any:
            return getattr(real, name)

    server._session = Session()
    try:
        server.serve(Recorder(server), concurrency=1)
    finally:
        server._session = real
    assert states == ["ready"]
    cli = open_node("cli", "c")
    assert cli.wait_for_peers("sim", 1, 15) == ["s1"]
    reply = cli.request("sim", ExecuteRequest(header=cli.header(), code="x"), timeout=15)
    assert isinstance(reply, ExecuteResult) and reply.api_calls == ["x"]


# --- schema mismatch ---------------------------------------------------------------------
# A peer of another schema version is simulated on the wire: the same JSON with a field of
# another type, which is what an older or newer process sends.


def _alien(msg: Message, **changed: Any) -> bytes:
    return json.dumps({**json.loads(msgspec.json.encode(msg)), **changed}).encode()


def test_a_request_of_another_schema_is_answered_as_such_not_left_to_time_out(
    open_node: Open,
) -> None:
    """A request that does not decode as what the sim's key carries is refused at once with
    a typed, non-retryable `SchemaMismatch` reply to its id, and nothing runs."""
    server, handler, (cli,) = _serve(open_node, "c")
    replies: list[RpcError] = []
    cli.subscribe(topics.Topic(topics.rpc_reply(NS, "sim", "s1").key, RpcError), replies.append)
    req = ExecuteRequest(header=cli.header(), code="x")
    cli.publish_raw(REQ.key, _alien(req, code=["not", "a", "string"]))
    _wait(lambda: bool(replies), "a reply to the undecodable request")
    (reply,) = replies
    assert reply.header.parent_id == req.header.msg_id and reply.header.sender == "s1"
    assert (reply.error_kind, reply.retryable) == ("SchemaMismatch", False)
    assert "could not decode the request" in reply.message
    assert server.stats.dropped_malformed == 1 and handler.codes() == []
    # the node goes on serving what it can decode
    ok = cli.request("sim", ExecuteRequest(header=cli.header(), code="after"), timeout=15)
    assert isinstance(ok, ExecuteResult) and handler.codes() == ["after"]


def test_a_reply_of_another_schema_completes_its_request_with_a_typed_error(
    open_node: Open,
) -> None:
    """The requester side: a reply that does not decode still names its request in its
    header, so the request fails at once with `SchemaMismatch` instead of a timeout."""
    server = open_node("sim", "s1")
    rep_key = topics.rpc_reply(NS, "sim", "s1").key

    def answer(key: str, payload: bytes, t_ns: int) -> None:
        req = msgspec.json.decode(payload, type=ExecuteRequest)
        reply = ExecuteResult(header=server.header(parent=req), ok=True)
        server.publish_raw(rep_key, _alien(reply, ok={"newer": "type"}))

    server.subscribe_raw(REQ.key, answer)
    server.announce()
    cli = open_node("cli", "c")
    assert cli.wait_for_peers("sim", 1, 15) == ["s1"]
    with pytest.raises(SchemaMismatch, match="reply from sim/s1 could not be decoded") as err:
        cli.request("sim", ExecuteRequest(header=cli.header(), code="x"), timeout=600)
    assert not err.value.retryable and cli.stats.dropped_malformed == 1


def test_a_reply_that_cannot_be_published_is_replaced_by_a_typed_error(
    open_node: Open,
) -> None:
    """A handler that returns a message its reply key does not carry (a bug) must not leave
    the requester waiting: it gets the publishing error as an `RpcError`."""
    server = open_node("sim", "s1")
    server.serve(lambda req: SolveResult(header=server.header(parent=req), code=""), concurrency=1)
    cli = open_node("cli", "c")
    assert cli.wait_for_peers("sim", 1, 15) == ["s1"]
    with pytest.raises(RemoteError, match="SolveResult cannot be published") as err:
        cli.request("sim", ExecuteRequest(header=cli.header(), code="x"), timeout=600)
    assert err.value.error_kind == "TypeError"
