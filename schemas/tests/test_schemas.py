from __future__ import annotations

import jsonschema
import msgspec
import pytest
from triplebus import schemas
from triplebus.schemas import (
    SCHEMA_VERSION,
    EpisodeResult,
    ExecuteRequest,
    Header,
    Status,
    all_message_types,
    json_schema,
    topics,
)

H = Header(msg_id="n/1", sender="n", sent_ns=1, seq=1)


def test_every_message_type_exports_a_valid_json_schema() -> None:
    types = all_message_types()
    assert len(types) >= 30
    for tp in types:
        schema = json_schema(tp)
        jsonschema.Draft202012Validator.check_schema(schema)


def test_union_schema_validates_each_member() -> None:
    tp = topics.RPC["sim"][1]
    validator = jsonschema.Draft202012Validator(json_schema(tp))
    msg = schemas.ExecuteResult(header=H, ok=False, error_kind="NameError", error_line=3)
    validator.validate(msgspec.json.decode(msgspec.json.encode(msg)))
    with pytest.raises(jsonschema.ValidationError):
        validator.validate({"type": "ExecuteResult", "ok": True})  # no header


def test_header_is_common_and_versioned() -> None:
    assert H.v == SCHEMA_VERSION
    for tp in all_message_types():
        assert "header" in tp.__struct_fields__, tp


def test_older_reader_decodes_message_from_newer_schema() -> None:
    # A newer writer added fields (top level and in the header); the old reader skips them.
    newer = {
        "type": "Status",
        "header": {**msgspec.to_builtins(H), "trace_id": "abc", "v": SCHEMA_VERSION + 1},
        "role": "solver",
        "instance": "solver-1",
        "gpu_util": 0.93,
        "queue": {"depth": 3},
    }
    msg = msgspec.json.decode(
        msgspec.json.encode(newer),
        type=topics.type_for_key(topics.status("lab", "solver", "solver-1").key),
    )
    assert isinstance(msg, Status)
    assert msg.role == "solver" and msg.header.v == SCHEMA_VERSION + 1


def test_unknown_message_kind_is_a_typed_decode_error() -> None:
    dec = msgspec.json.Decoder(topics.RPC["sim"][0])
    with pytest.raises(msgspec.ValidationError, match="Invalid value 'Teleport'"):
        dec.decode(b'{"type": "Teleport", "header": {}}')


def test_messages_are_frozen() -> None:
    req = ExecuteRequest(header=H, code="pri.reset_robot()")
    with pytest.raises(AttributeError):
        req.code = "x"  # type: ignore[misc]


def test_topic_builders_stay_under_namespace_and_map_back_to_types() -> None:
    ns = "lab"
    built = [
        topics.rpc_request(ns, "solver", "s1"),
        topics.rpc_reply(ns, "solver", "s1"),
        topics.llm(ns, "solver", "s1"),
        topics.control(ns, "solver"),
        topics.control_ack(ns, "solver", "s1"),
        topics.library_update(ns),
        topics.skill_verdict(ns),
        topics.event(ns, "sim", "sim1"),
        topics.status(ns, "sim", "sim1"),
    ]
    for topic in built:
        assert topic.key.startswith("triplebus/lab/")
        assert topics.type_for_key(topic.key) == topic.type
    assert topics.alive("lab", "sim", "w1") == "triplebus/lab/alive/sim/w1"
    # the key earlier versions also broadcast each result on: still read in their logs
    assert topics.type_for_key("triplebus/lab/episode/result") is EpisodeResult
    assert topics.everything("lab") == "triplebus/lab/**"


@pytest.mark.parametrize("bad", ["", "a/b", "*", "**", "x$y", "q?"])
def test_topic_builders_refuse_bad_chunks(bad: str) -> None:
    with pytest.raises(ValueError, match="invalid key chunk"):
        topics.library_update(bad)
    with pytest.raises(ValueError, match="invalid key chunk"):
        topics.rpc_request("lab", "sim", bad)


def test_unknown_role_and_key_are_refused() -> None:
    with pytest.raises(ValueError, match="serves no requests"):
        topics.rpc_request("lab", "teleporter", "t1")
    with pytest.raises(ValueError, match="no triplebus topic"):
        topics.type_for_key("triplebus/lab/nowhere")
    with pytest.raises(ValueError, match="not a triplebus key"):
        topics.type_for_key("other/lab/episode/result")
