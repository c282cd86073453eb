"""The per-message header: ids without a uuid, causal links, episode inheritance."""

from __future__ import annotations

import threading

from triplebus.runtime._bus import header_factory
from triplebus.schemas import SCHEMA_VERSION, Event


def test_ids_are_sender_and_a_per_sender_sequence() -> None:
    header = header_factory("solver-a")
    first, second = header(), header()
    assert (first.msg_id, first.seq) == ("solver-a/1", 1)
    assert (second.msg_id, second.seq) == ("solver-a/2", 2)
    assert first.sender == "solver-a" and first.v == SCHEMA_VERSION
    assert first.episode_id == "" and first.parent_id == ""
    assert 0 < first.sent_ns <= second.sent_ns
    # Two factories (two processes) number independently; the sender keeps the ids apart.
    assert header_factory("solver-b")().msg_id == "solver-b/1"


def test_a_reply_names_its_parent_and_inherits_the_episode() -> None:
    header = header_factory("sim")
    request = Event(header=header_factory("sup")(episode_id="ep7"), kind="k", message="")
    reply = header(parent=request)
    assert reply.parent_id == request.header.msg_id == "sup/1"
    assert reply.episode_id == "ep7"
    # An explicit episode wins over the parent's, including an explicit empty one.
    assert header(parent=request, episode_id="ep8").episode_id == "ep8"
    assert header(parent=request, episode_id="").episode_id == ""
    assert header(episode_id="ep9").episode_id == "ep9"


def test_ids_stay_unique_across_threads() -> None:
    header = header_factory("busy")
    ids: list[list[str]] = [[] for _ in range(4)]

    def work(out: list[str]) -> None:
        for _ in range(5000):
            out.append(header().msg_id)

    threads = [threading.Thread(target=work, args=(out,)) for out in ids]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    every = [i for out in ids for i in out]
    assert len(set(every)) == len(every) == 20000
