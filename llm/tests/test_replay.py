"""ReplayBackend: answers from recorded LLMExchange messages, in memory and from MCAP files."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import msgspec
import pytest
from mcap.writer import Writer
from triplebus.llm import (
    LLMCall,
    LLMConfigError,
    ReplayBackend,
    ReplayedError,
    ReplayMiss,
    make_backend,
    prompt_digest,
    read_exchanges,
)
from triplebus.schemas import ChatMessage, Event, Header, LLMExchange, ModelConfig, json_schema

_seq = 0


def header() -> Header:
    global _seq
    _seq += 1
    return Header(msg_id=f"rec/{_seq}", sender="rec", sent_ns=_seq, seq=_seq)


def msgs(user: str) -> list[ChatMessage]:
    return [ChatMessage(role="system", content="sys"), ChatMessage(role="user", content=user)]


def exchange(role: str, user: str, response: str, **kw: Any) -> LLMExchange:
    return LLMExchange(
        header=header(),
        role=role,
        backend="openai",
        model="qwen-7b",
        messages=msgs(user),
        response=response,
        prompt_tokens=10,
        completion_tokens=3,
        **kw,
    )


def ask(role: str, user: str) -> LLMCall:
    return LLMCall(role=role, messages=msgs(user))


def test_hit_returns_recorded_answer() -> None:
    b = ReplayBackend.from_exchanges([exchange("solver", "task A", "code A")])
    r = b.complete(ask("solver", "task A"))
    assert (r.text, r.model, r.backend) == ("code A", "qwen-7b", "replay")
    assert (r.prompt_tokens, r.completion_tokens) == (10, 3)
    assert b.remaining == 0 and b.total == 1


def test_repeated_prompts_are_answered_in_recorded_order() -> None:
    b = ReplayBackend(
        [
            exchange("solver", "task A", "first"),
            exchange("solver", "task B", "other"),
            exchange("solver", "task A", "second"),
        ]
    )
    assert b.complete(ask("solver", "task A")).text == "first"
    assert b.complete(ask("solver", "task A")).text == "second"
    assert b.complete(ask("solver", "task B")).text == "other"
    with pytest.raises(ReplayMiss, match="all 2 recorded answer"):
        b.complete(ask("solver", "task A"))


def test_miss_names_role_digest_and_where_the_prompt_diverges() -> None:
    b = ReplayBackend([exchange("solver", "put red_block on the mug", "x")])
    with pytest.raises(ReplayMiss) as ei:
        b.complete(ask("solver", "put blue_block on the mug"))
    e = ei.value
    assert e.role == "solver"
    assert e.digest == prompt_digest("solver", msgs("put blue_block on the mug"))
    assert "solver" in str(e) and e.digest in str(e)
    assert "diverges at char" in str(e)
    assert "red_block" in e.detail and "blue_block" in e.detail


def test_same_prompt_for_another_role_is_a_miss() -> None:
    b = ReplayBackend([exchange("solver", "same", "x")])
    with pytest.raises(ReplayMiss, match=r"roles recorded: \['solver'\]"):
        b.complete(ask("simplifier", "same"))


def test_message_roles_are_part_of_the_prompt() -> None:
    b = ReplayBackend([exchange("solver", "same", "x")])
    swapped = LLMCall(
        role="solver",
        messages=[
            ChatMessage(role="user", content="sys"),
            ChatMessage(role="user", content="same"),
        ],
    )
    with pytest.raises(ReplayMiss):
        b.complete(swapped)


def test_recorded_failure_is_replayed_unless_skipped() -> None:
    log = [
        exchange("solver", "t", "", error="LLMTimeout: ..."),
        exchange("solver", "t", "after retry"),
    ]
    b = ReplayBackend(log)
    with pytest.raises(ReplayedError, match="LLMTimeout"):
        b.complete(ask("solver", "t"))
    assert b.complete(ask("solver", "t")).text == "after retry"
    assert ReplayBackend(log, skip_errors=True).complete(ask("solver", "t")).text == "after retry"


def test_concurrent_calls_each_get_one_answer() -> None:
    b = ReplayBackend([exchange("solver", "t", f"answer {i}") for i in range(50)])
    got: list[str] = []
    lock = threading.Lock()

    def worker() -> None:
        for _ in range(10):
            text = b.complete(ask("solver", "t")).text
            with lock:
                got.append(text)

    threads = [threading.Thread(target=worker) for _ in range(5)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(10)
    assert sorted(got) == sorted(f"answer {i}" for i in range(50))


def write_mcap(
    path: Path, exchanges: list[LLMExchange], *, with_union: bool = True, chunked: bool = True
) -> None:
    enc = msgspec.json.Encoder()
    with path.open("wb") as f:
        w = Writer(f, use_chunking=chunked)
        w.start()
        sid = w.register_schema(
            "triplebus.LLMExchange", "jsonschema", enc.encode(json_schema(LLMExchange))
        )
        cid = w.register_channel("triplebus/t/llm/solver", "json", sid)
        ev_sid = w.register_schema("triplebus.Event", "jsonschema", enc.encode(json_schema(Event)))
        ev_cid = w.register_channel("triplebus/t/event", "json", ev_sid)
        t = 1
        w.add_message(
            ev_cid,
            log_time=t,
            publish_time=t,
            data=enc.encode(Event(header=header(), kind="k", message="m")),
        )
        for ex in exchanges:
            t += 1
            w.add_message(cid, log_time=t, publish_time=t, data=enc.encode(ex))
        if with_union:
            union = LLMExchange | Event
            u_sid = w.register_schema(
                "triplebus.LLMExchange|Event", "jsonschema", enc.encode(json_schema(union))
            )
            u_cid = w.register_channel("triplebus/t/mixed", "json", u_sid)
            t += 1
            w.add_message(
                u_cid,
                log_time=t,
                publish_time=t,
                data=enc.encode(Event(header=header(), kind="k", message="m")),
            )
            t += 1
            w.add_message(
                u_cid,
                log_time=t,
                publish_time=t,
                data=enc.encode(exchange("critic", "judge", '{"accept": true}')),
            )
        w.finish()


def test_from_mcap_reads_exchange_channels_in_order(tmp_path: Path) -> None:
    path = tmp_path / "episode.mcap"
    write_mcap(path, [exchange("solver", "t", "one"), exchange("solver", "t", "two")])
    assert [e.response for e in read_exchanges(path)] == ["one", "two", '{"accept": true}']
    b = ReplayBackend.from_mcap(path)
    assert b.model == "replay:episode.mcap"
    assert b.complete(ask("solver", "t")).text == "one"
    assert b.complete(ask("solver", "t")).text == "two"
    assert b.complete(ask("critic", "judge")).text == '{"accept": true}'


def test_make_backend_replay_from_config(tmp_path: Path) -> None:
    path = tmp_path / "e.mcap"
    write_mcap(path, [exchange("solver", "t", "one")], with_union=False)
    b = make_backend(ModelConfig(backend="replay", model="x", replay_file=str(path)))
    assert isinstance(b, ReplayBackend)
    assert b.complete(ask("solver", "t")).text == "one"


def test_cut_off_log_replays_what_was_written_before_the_damage(tmp_path: Path) -> None:
    path = tmp_path / "crashed.mcap"
    log = [exchange("solver", "t", "one"), exchange("solver", "t", "two")]
    write_mcap(path, log, with_union=False, chunked=False)
    data = path.read_bytes()
    last = data.rindex(b'"two"')
    path.write_bytes(data[: last + 2])  # cut inside the second exchange, as a kill -9 would
    assert [e.response for e in read_exchanges(path)] == ["one"]
    b = ReplayBackend.from_mcap(path)
    assert b.complete(ask("solver", "t")).text == "one"
    with pytest.raises(LLMConfigError, match="not a readable MCAP"):
        list(read_exchanges(path, strict=True))


def test_replay_config_errors(tmp_path: Path) -> None:
    with pytest.raises(LLMConfigError, match="replay_file"):
        make_backend(ModelConfig(backend="replay"))
    with pytest.raises(LLMConfigError, match="cannot open replay file"):
        ReplayBackend.from_mcap(tmp_path / "absent.mcap")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"definitely not an mcap file")
    with pytest.raises(LLMConfigError, match="not a readable MCAP"):
        ReplayBackend.from_mcap(junk)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(LLMConfigError, match="not a readable MCAP"):
        ReplayBackend.from_mcap(empty)
