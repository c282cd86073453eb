"""McapLog, GapTracker, Recorder rotation, recover, readers, comparison: no bus needed."""

from __future__ import annotations

import io
import json
import time
from pathlib import Path

import msgspec
import pytest
from mcap.reader import make_reader
from recorder_testkit import NS, episode_messages, wait_until, write_episode_log
from triplebus.llm import ReplayBackend, read_exchanges
from triplebus.runtime import ConfigError, NodeConfig
from triplebus.schemas import (
    Event,
    Header,
    LLMExchange,
    SimplifyResult,
    SolveResult,
    TaskSubmission,
    topics,
)
from triplebus.services.recorder import (
    GAPS_METADATA,
    GapTracker,
    LogReader,
    McapLog,
    Recorder,
    RecorderConfig,
    RecorderError,
    TopicTypeChanged,
    compare_payloads,
    load_recorder_config,
    read_messages,
    recover,
)
from triplebus.services.recorder._inspect import inspect_log


def _event(seq: int, sender: str = "s") -> bytes:
    h = Header(msg_id=f"{sender}/{seq}", sender=sender, sent_ns=time.time_ns(), seq=seq)
    return msgspec.json.encode(Event(header=h, kind="k", message="m"))


def test_type_change_on_a_topic_is_refused_and_finish_is_idempotent() -> None:
    buf = io.BytesIO()
    key = topics.rpc_request(NS, "supervisor", "sup-1").key
    lg = McapLog(buf)
    lg.write(key, _event(1), 1)  # payload verbatim; the channel type comes from the key
    with pytest.raises(TopicTypeChanged, match="cannot change"):
        lg.write(key, _event(2), 2, tp=Event)
    lg.write(key, _event(3), 3, tp=TaskSubmission)  # the same type is fine
    lg.finish()
    lg.finish()
    with pytest.raises(RecorderError):
        lg.write(key, _event(4), 4)
    buf.seek(0)
    reader = make_reader(buf)
    assert [m.sequence for _, _, m in reader.iter_messages()] == [1, 3]
    assert len(reader.get_summary().schemas) == 1  # type: ignore[union-attr]


def test_one_schema_per_type_one_channel_per_key() -> None:
    buf = io.BytesIO()
    with McapLog(buf) as lg:
        for inst in ("a", "b"):
            lg.write(topics.event(NS, "cli", inst).key, _event(1, inst), 1)
    buf.seek(0)
    s = make_reader(buf).get_summary()
    assert s is not None and len(s.channels) == 2 and len(s.schemas) == 1


def test_gap_tracker_counts_fills_and_duplicates() -> None:
    g = GapTracker()
    for seq in (1, 2, 5, 3, 3, 9):
        g.observe("x", seq)
    rep = g.report()["senders"]["x"]
    assert rep["missing"] == 4  # 4, 6, 7, 8
    assert rep["duplicates"] == 1 and rep["reordered"] == 1
    assert rep["ranges"] == [[4, 4], [6, 8]]
    nxt = GapTracker(g.last_seqs())
    nxt.observe("x", 12)  # continuity across a rotation: 10, 11 lost at the boundary
    assert nxt.missing_total == 2


def test_config_is_validated() -> None:
    with pytest.raises(ConfigError, match="flush_s"):
        load_recorder_config(None, ["flush_s=5"])
    with pytest.raises(ConfigError, match="nope"):
        load_recorder_config(None, ["nope=1"])


def test_node_overrides_without_a_file_keep_the_recorder_role() -> None:
    cfg = load_recorder_config(None, ["node.ns=lab", 'node.bus.connect=["tcp/127.0.0.1:7447"]'])
    assert (cfg.node.role, cfg.node.ns) == ("recorder", "lab")
    assert cfg.node.bus.connect == ["tcp/127.0.0.1:7447"]


def _cfg(tmp: Path, **kw: object) -> RecorderConfig:
    return RecorderConfig(
        node=NodeConfig(role="recorder", ns=NS), path=str(tmp / "r.mcap"), flush_s=0.05, **kw
    )  # type: ignore[arg-type]


def test_rotation_by_size_keeps_every_message_and_gap_continuity(tmp_path: Path) -> None:
    key = topics.event(NS, "cli", "x").key
    with Recorder(_cfg(tmp_path, rotate_bytes=40_000, chunk_bytes=4096, compression="none")) as rec:
        rec.peer("solver", "s1", True)
        for seq in range(1, 1001):
            if seq != 500:
                rec.submit(key, _event(seq), time.time_ns())
    assert len(rec.files) > 2
    seqs, missing, joins = [], 0, 0
    for f in rec.files:
        r = LogReader(f)
        for m in r.messages():
            if m.topic == key:
                seqs.append(m.seq)
            else:
                joins += 1
        assert r.complete
        missing += int((r.meta(GAPS_METADATA) or {})["missing_total"])
    assert seqs == [s for s in range(1, 1001) if s != 500]
    assert missing == 1
    assert joins == len(rec.files)  # every file starts with who is on the bus


def test_rotation_by_duration(tmp_path: Path) -> None:
    key = topics.event(NS, "cli", "x").key
    with Recorder(_cfg(tmp_path, rotate_s=0.1)) as rec:
        rec.submit(key, _event(1), time.time_ns())
        wait_until(lambda: len(rec.files) >= 2, 10, "a time-based rotation")
        rec.submit(key, _event(2), time.time_ns())
    seqs = []
    for f in rec.files:
        r = LogReader(f)
        seqs.append([m.seq for m in r.messages()])
        assert r.complete
    assert seqs[0] == [1] and [s for part in seqs[1:] for s in part] == [2]


def test_recover_a_file_cut_inside_a_chunk(tmp_path: Path) -> None:
    src = tmp_path / "full.mcap"
    key = topics.event(NS, "cli", "x").key
    with McapLog(src, chunk_bytes=2000) as lg:
        for seq in range(1, 201):
            lg.write(key, _event(seq), seq)
    data = src.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    rep = recover(cut, tmp_path / "fixed.mcap")
    assert not rep.was_complete and 0 < rep.messages < 200
    got = [m.seq for m in LogReader(tmp_path / "fixed.mcap").messages()]
    assert got == list(range(1, len(got) + 1))  # a clean prefix, nothing invented


def test_read_messages_and_llm_exchanges_feed_the_replay_backend(tmp_path: Path) -> None:
    path = tmp_path / "ep.mcap"
    msgs = write_episode_log(path)
    got = list(read_messages(path))
    assert [m for _, _, m in got] == [m for _, m in msgs]
    solver = list(read_messages(path, topics=["triplebus/*/rpc/solver/*/rep"]))
    assert [type(m) for _, _, m in solver] == [SolveResult, SolveResult]
    ex = list(read_exchanges(path))  # the replay backend's reader: the one reader of exchanges
    assert len(ex) == 1 and isinstance(ex[0], LLMExchange)
    assert ReplayBackend.from_exchanges(ex).total == 1


def test_compare_payloads_ignores_ids_and_times() -> None:
    a = [m for _, m in episode_messages()]
    b = [m for _, m in episode_messages("other")]
    b = [
        msgspec.structs.replace(m, header=msgspec.structs.replace(m.header, msg_id="z", sent_ns=1))
        for m in b
    ]
    assert compare_payloads(a, b).equal
    i = next(i for i, m in enumerate(b) if isinstance(m, SimplifyResult))
    b[i] = msgspec.structs.replace(b[i], tasks=["something else"])
    res = compare_payloads(a, [msgspec.json.encode(m) for m in b])
    assert not res.equal and any("tasks" in d for d in res.differences)
    assert "length" in compare_payloads(a, b[:-1]).differences[0]


def test_unknown_keys_are_recorded_with_a_permissive_schema(tmp_path: Path) -> None:
    p = tmp_path / "u.mcap"
    with McapLog(p) as lg:
        lg.write(f"triplebus/{NS}/not/a/topic", b"[1, 2]", 5)
    with p.open("rb") as f:
        r = make_reader(f)
        ((schema, _, msg),) = list(r.iter_messages())
        meta = {m.name: m.metadata for m in r.iter_metadata()}
    assert schema is not None and schema.name == "triplebus.Unknown"
    assert json.loads(schema.data)["title"] == "triplebus.Unknown"
    assert msg.data == b"[1, 2]"
    assert meta["triplebus.recorder"]["unknown_messages"] == "1"


def test_a_reported_unsent_request_is_not_a_gap(tmp_path: Path) -> None:
    key = topics.event(NS, "cli", "s").key
    unsent = msgspec.json.encode(
        Event(
            header=Header(msg_id="s/4", sender="s", sent_ns=time.time_ns(), seq=4),
            kind="unsent",
            message="ExecuteRequest s/3 was not sent: no live sim",
            detail={"seq": 3, "msg_id": "s/3", "role": "sim"},
        )
    )
    with Recorder(_cfg(tmp_path)) as rec:
        for payload in (_event(1), _event(2), unsent, _event(5), _event(7)):
            rec.submit(key, payload, time.time_ns())
    (f,) = rec.files
    reader = LogReader(f)
    assert [m.seq for m in reader.messages() if m.topic == key] == [1, 2, 4, 5, 7]
    meta = reader.meta(GAPS_METADATA) or {}
    assert meta["missing_total"] == "1"  # seq 6: really lost; seq 3 was never sent
    assert "unsent=1" in meta["sender.s"] and "missing=1" in meta["sender.s"]


def test_what_a_reconnected_sender_says_it_may_have_lost_is_explained_not_missing(
    tmp_path: Path,
) -> None:
    """A node cut off the bus publishes `reconnected` with the numbers that may be lost:
    those the log misses count as explained; a gap outside the range stays missing. The file
    and `inspect`'s own count from the headers agree, and `inspect` lists the fault."""
    key = topics.event(NS, "cli", "s").key
    back = msgspec.json.encode(
        Event(
            header=Header(msg_id="s/9", sender="s", sent_ns=time.time_ns(), seq=9),
            level="warning",
            kind="reconnected",
            message="reconnected after 15.2 s without a link to the bus",
            detail={"down_s": 15.2, "lost_seq_from": 4, "lost_seq_to": 8},
        )
    )
    with Recorder(_cfg(tmp_path)) as rec:
        for payload in (_event(1), _event(3), _event(4), back, _event(10)):
            rec.submit(key, payload, time.time_ns())
    (f,) = rec.files
    reader = LogReader(f)
    assert len(list(reader.messages())) == 5  # the metadata is read on the way
    meta = reader.meta(GAPS_METADATA) or {}
    assert meta["missing_total"] == "1" and meta["explained_total"] == "4"  # 2 lost; 5-8 told
    assert "explained=4" in meta["sender.s"]
    tracker = GapTracker()
    for seq in (1, 3, 4):
        tracker.observe("s", seq)
    tracker.observe("s", 9)
    assert tracker.observe_explained("s", 4, 8) == 4
    assert tracker.report()["senders"]["s"]["ranges"] == [[2, 2]]
    summary = inspect_log(f)
    assert any("s reconnected: reconnected after 15.2 s" in line for line in summary.faults)


def test_only_a_sender_s_own_event_explains_its_gaps_and_a_late_arrival_is_received() -> None:
    """Another process cannot explain a sender's losses away: the account must come on the
    sender's own event key, under the role of its heartbeats, and name only numbers below
    its own. A number told lost that arrives after all is received, not a duplicate."""
    from triplebus.services.recorder._log import account

    def told(sender: str, seq: int, lo: int, hi: int) -> Event:
        return Event(
            header=Header(msg_id=f"{sender}/{seq}", sender=sender, sent_ns=1, seq=seq),
            kind="reconnected",
            message="x",
            detail={"lost_seq_from": lo, "lost_seq_to": hi},
        )

    g = GapTracker()
    for seq in (1, 2, 9, 20):
        g.observe("sup-1", seq)
    roles = {"sup-1": "supervisor"}
    forged = told("sup-1", 20, 1, 19)
    assert not account(g, topics.event(NS, "solver", "sup-1").key, forged, roles)  # not its role
    assert not account(g, topics.event(NS, "supervisor", "evil").key, forged, roles)  # not its key
    assert not account(g, topics.event(NS, "supervisor", "sup-1").key, told("sup-1", 20, 1, 25),
                       roles)  # fmt: skip  # above its own number
    assert not account(g, topics.event(NS, "supervisor", "sup-1").key, told("sup-1", 20, 3, 12),
                       roles)  # fmt: skip  # does not end just below its own number
    assert g.report()["senders"]["sup-1"]["missing"] == 16
    assert account(g, topics.event(NS, "supervisor", "sup-1").key, told("sup-1", 20, 10, 19),
                   roles)  # fmt: skip
    s = g.report()["senders"]["sup-1"]
    assert (s["missing"], s["explained"]) == (6, 10)  # 3..8 still missing
    g.observe("sup-1", 15)  # told lost, arrived late
    s = g.report()["senders"]["sup-1"]
    assert (s["explained"], s["duplicates"], s["received"]) == (9, 0, 5)
