"""OpenAIBackend against a real chat-completions HTTP server on loopback."""

from __future__ import annotations

import json
import socket
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from scripted_chat_server import ChatServer, Reply, completion
from triplebus.agents.summarizer.prompt import CRITIC_PROMPT
from triplebus.llm import (
    NO_API_KEY,
    LLMCall,
    LLMConfigError,
    LLMHTTPError,
    LLMMalformedResponse,
    LLMSecrets,
    LLMTimeout,
    LLMTruncated,
    LLMUnavailable,
    OpenAIBackend,
    RetryPolicy,
    endpoint_listed,
    load_env_file,
    make_backend,
    resolve_api_key,
)
from triplebus.schemas import ChatMessage, ModelConfig


@pytest.fixture
def server() -> Iterator[ChatServer]:
    s = ChatServer()
    try:
        yield s
    finally:
        s.close()


class Sleeps:
    """Records backoff pauses instead of sleeping."""

    def __init__(self) -> None:
        self.calls: list[float] = []

    def __call__(self, s: float) -> None:
        self.calls.append(s)


def cfg(url: str, **kw: Any) -> ModelConfig:
    base: dict[str, Any] = {
        "backend": "openai",
        "model": "test-model",
        "base_url": url,
        "timeout_s": 5.0,
        "retries": 2,
    }
    base.update(kw)
    return ModelConfig(**base)


def call(**kw: Any) -> LLMCall:
    base: dict[str, Any] = {
        "role": "simplifier",
        "messages": [
            ChatMessage(role="system", content="be brief"),
            ChatMessage(role="user", content="hi"),
        ],
    }
    base.update(kw)
    return LLMCall(**base)


@pytest.fixture
def backend_for(server: ChatServer) -> Iterator[Any]:
    made: list[OpenAIBackend] = []

    def make(**kw: Any) -> tuple[OpenAIBackend, Sleeps]:
        sleeps = Sleeps()
        retry = kw.pop("retry", RetryPolicy(retries=kw.get("retries", 2), backoff_s=0.01))
        api_key = kw.pop("api_key", NO_API_KEY)
        b = OpenAIBackend(cfg(server.url, **kw), api_key=api_key, retry=retry, sleep=sleeps)
        made.append(b)
        return b, sleeps

    yield make
    for b in made:
        b.close()


@pytest.mark.timeout(10)
def test_success_returns_text_model_and_tokens(server: ChatServer, backend_for: Any) -> None:
    server.script.append(Reply(body=completion("the answer")))
    b, _ = backend_for(temperature=0.3, max_tokens=77)
    reply = b.complete(call(params={"top_k": 5}))
    assert reply.text == "the answer"
    assert reply.model == "served-model"
    assert reply.backend == "openai"
    assert (reply.prompt_tokens, reply.completion_tokens) == (11, 7)
    (seen,) = server.seen
    assert seen.path == "/v1/chat/completions"
    assert seen.body["model"] == "test-model"
    assert seen.body["messages"] == [
        {"role": "system", "content": "be brief"},
        {"role": "user", "content": "hi"},
    ]
    assert seen.body["temperature"] == 0.3
    assert seen.body["max_tokens"] == 77
    assert seen.body["top_k"] == 5  # backend-specific knobs pass through
    assert "response_format" not in seen.body


@pytest.mark.timeout(10)
def test_call_params_override_config(server: ChatServer, backend_for: Any) -> None:
    b, _ = backend_for(temperature=0.0, max_tokens=100)
    b.complete(call(params={"temperature": 0.9, "max_tokens": 5}))
    assert server.seen[0].body["temperature"] == 0.9
    assert server.seen[0].body["max_tokens"] == 5


@pytest.mark.timeout(10)
def test_stop_sequences_from_the_config_are_sent_and_a_call_may_replace_them(
    server: ChatServer, backend_for: Any
) -> None:
    b, _ = backend_for(stop=["```\n\n"])
    b.complete(call())
    b.complete(call(params={"stop": ["END"]}))
    assert [s.body.get("stop") for s in server.seen] == [["```\n\n"], ["END"]]
    plain, _ = backend_for()
    plain.complete(call())
    assert "stop" not in server.seen[2].body


@pytest.mark.timeout(10)
def test_json_schema_mode_sends_response_format(server: ChatServer, backend_for: Any) -> None:
    schema = CRITIC_PROMPT.response_schema()
    assert schema is not None
    server.script.append(Reply(body=completion('{"accept": true, "reason": "ok"}')))
    b, _ = backend_for(json_schema=True)
    reply = b.complete(call(role="critic", response_schema=schema))
    assert json.loads(reply.text) == {"accept": True, "reason": "ok"}
    fmt = server.seen[0].body["response_format"]
    assert fmt["type"] == "json_schema"
    assert fmt["json_schema"]["name"] == "triplebus_critic"
    assert fmt["json_schema"]["strict"] is True
    assert fmt["json_schema"]["schema"] == schema


@pytest.mark.timeout(10)
def test_json_object_format_sends_the_schema_in_llama_cpp_form(
    server: ChatServer, backend_for: Any
) -> None:
    schema = CRITIC_PROMPT.response_schema()
    assert schema is not None
    server.script.append(Reply(body=completion('{"accept": true, "reason": "ok"}')))
    b, _ = backend_for(json_schema=True, json_format="json_object")
    b.complete(call(role="critic", response_schema=schema))
    assert server.seen[0].body["response_format"] == {"type": "json_object", "schema": schema}


@pytest.mark.timeout(10)
def test_schema_not_sent_when_config_disables_it(server: ChatServer, backend_for: Any) -> None:
    b, _ = backend_for(json_schema=False)
    b.complete(call(role="critic", response_schema=CRITIC_PROMPT.response_schema()))
    assert "response_format" not in server.seen[0].body


@pytest.mark.timeout(10)
def test_500_then_success_is_retried(server: ChatServer, backend_for: Any) -> None:
    server.script.extend([Reply(status=500, body=b'{"error": "busy"}'), Reply()])
    b, sleeps = backend_for(retries=2)
    assert b.complete(call()).text == "hello"
    assert len(server.seen) == 2
    assert sleeps.calls == [0.01]


@pytest.mark.timeout(10)
def test_persistent_500_raises_after_bounded_retries(server: ChatServer, backend_for: Any) -> None:
    server.default = Reply(status=503, body=b'{"error": {"message": "model loading"}}')
    b, sleeps = backend_for(retries=2)
    with pytest.raises(LLMHTTPError) as ei:
        b.complete(call())
    e = ei.value
    assert e.status == 503
    assert "model loading" in e.body
    assert e.attempts == 3
    assert e.retryable
    assert len(server.seen) == 3
    assert sleeps.calls == [0.01, 0.02]  # exponential backoff, none after the last attempt
    assert "HTTP 503" in str(e) and "swap" in str(e)


@pytest.mark.timeout(10)
def test_client_error_is_not_retried(server: ChatServer, backend_for: Any) -> None:
    server.default = Reply(status=401, body=b'{"error": {"message": "bad key"}}')
    b, sleeps = backend_for(retries=3)
    with pytest.raises(LLMHTTPError) as ei:
        b.complete(call())
    assert ei.value.status == 401 and not ei.value.retryable
    assert len(server.seen) == 1 and sleeps.calls == []
    assert "API key" in str(ei.value)


@pytest.mark.timeout(10)
def test_retry_after_is_honoured_within_the_cap(server: ChatServer, backend_for: Any) -> None:
    server.script.extend([Reply(status=429, headers={"Retry-After": "0.04"}), Reply()])
    b, sleeps = backend_for(retry=RetryPolicy(retries=1, backoff_s=0.01, backoff_max_s=0.05))
    b.complete(call())
    assert sleeps.calls == [0.04]
    server.script.extend([Reply(status=429, headers={"Retry-After": "3600"}), Reply()])
    b.complete(call())
    assert sleeps.calls[-1] == 0.05


@pytest.mark.timeout(10)
def test_timeout_is_typed_and_bounded(server: ChatServer, backend_for: Any) -> None:
    server.default = Reply(delay_s=8.0)  # far beyond the timeout; released at teardown
    b, sleeps = backend_for(timeout_s=0.3, retries=1)
    with pytest.raises(LLMTimeout) as ei:
        b.complete(call())
    assert ei.value.attempts == 2
    assert ei.value.timeout_s == 0.3
    assert len(server.seen) == 2
    assert len(sleeps.calls) == 1
    assert "timeout_s" in str(ei.value)


@pytest.mark.timeout(10)
def test_not_json_body_is_malformed(server: ChatServer, backend_for: Any) -> None:
    server.default = Reply(body=b"<html>proxy error</html>", content_type="text/html")
    b, _ = backend_for()
    with pytest.raises(LLMMalformedResponse) as ei:
        b.complete(call())
    assert "proxy error" in ei.value.raw
    assert "base_url" in str(ei.value)
    assert len(server.seen) == 1  # not retried


@pytest.mark.parametrize(
    "body",
    [
        b'{"id": "x"}',
        b'{"id": "x", "choices": []}',
        b'{"choices": [{"message": {"role": "assistant", "content": null}}]}',
        b'{"choices": "nope"}',
    ],
    ids=["missing-choices", "empty-choices", "null-content", "choices-not-a-list"],
)
@pytest.mark.timeout(10)
def test_unusable_completion_is_malformed(
    server: ChatServer, backend_for: Any, body: bytes
) -> None:
    server.default = Reply(body=body)
    b, _ = backend_for()
    with pytest.raises(LLMMalformedResponse):
        b.complete(call())


@pytest.mark.timeout(10)
def test_cut_off_answer_is_malformed(server: ChatServer, backend_for: Any) -> None:
    server.default = Reply(body=completion('{"tasks": ["Pick', finish="length"))
    b, _ = backend_for(max_tokens=3)
    with pytest.raises(LLMMalformedResponse) as ei:
        b.complete(call())
    assert "max_tokens" in str(ei.value)
    assert ei.value.raw == '{"tasks": ["Pick'
    assert isinstance(ei.value, LLMTruncated) and ei.value.max_tokens == 3
    # what the cut-off call cost, as the server reported it
    assert (ei.value.prompt_tokens, ei.value.completion_tokens) == (11, 7)
    with pytest.raises(LLMTruncated) as per_call:  # the budget the call itself asked for
        b.complete(call(params={"max_tokens": 7}))
    assert per_call.value.max_tokens == 7


@pytest.mark.timeout(10)
def test_unreachable_endpoint_is_unavailable() -> None:
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    sleeps = Sleeps()
    with (
        OpenAIBackend(
            cfg(f"http://127.0.0.1:{port}/v1", retries=1),
            retry=RetryPolicy(retries=1, backoff_s=0.01),
            sleep=sleeps,
        ) as b,
        pytest.raises(LLMUnavailable) as ei,
    ):
        b.complete(call())
    assert ei.value.attempts == 2
    assert len(sleeps.calls) == 1


@pytest.mark.timeout(10)
def test_api_key_from_env_file_is_sent_as_bearer(server: ChatServer, tmp_path: Path) -> None:
    env = tmp_path / "llm.env"
    env.write_text("# local secrets\nOTHER=1\nexport OPENAI_API_KEY='sk-from-file'\n")
    secrets = LLMSecrets(env_file=str(env))
    b = make_backend(cfg(server.url), secrets=secrets)
    assert isinstance(b, OpenAIBackend)
    try:
        b.complete(call())
    finally:
        b.close()
    assert server.seen[0].headers["authorization"] == "Bearer sk-from-file"


@pytest.mark.timeout(10)
def test_no_key_sends_placeholder(server: ChatServer, backend_for: Any) -> None:
    b, _ = backend_for()
    b.complete(call())
    assert server.seen[0].headers["authorization"] == f"Bearer {NO_API_KEY}"


def test_secrets_resolution_order(tmp_path: Path) -> None:
    env = tmp_path / "e.env"
    env.write_text('MY_KEY="quoted"\n')
    assert resolve_api_key(LLMSecrets(api_key="direct", env_file=str(env))) == "direct"
    assert resolve_api_key(LLMSecrets(env_file=str(env), api_key_var="MY_KEY")) == "quoted"
    assert resolve_api_key(None) == NO_API_KEY
    assert resolve_api_key(None, environ={"OPENAI_API_KEY": "from-env"}) == "from-env"
    assert load_env_file(env) == {"MY_KEY": "quoted"}


def test_secrets_errors_name_the_problem_without_the_secret(tmp_path: Path) -> None:
    with pytest.raises(LLMConfigError, match="cannot read env file"):
        resolve_api_key(LLMSecrets(env_file=str(tmp_path / "missing.env")))
    env = tmp_path / "e.env"
    env.write_text("OTHER=x\n")
    with pytest.raises(LLMConfigError, match=r"has no OPENAI_API_KEY.*\['OTHER'\]"):
        resolve_api_key(LLMSecrets(env_file=str(env)))
    env.write_text("this line holds sk-secret-value\n")
    with pytest.raises(LLMConfigError, match="bad line 1") as ei:
        load_env_file(env)
    assert "sk-secret-value" not in str(ei.value)


def test_retry_policy_bound() -> None:
    p = RetryPolicy(retries=2, backoff_s=0.5, backoff_max_s=8.0)
    assert [p.delay(n) for n in (1, 2, 3, 10)] == [0.5, 1.0, 2.0, 8.0]
    assert p.max_total_s(10.0) == 10.0 * 3 + 8.0 * 2


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"base_url": "127.0.0.1:8000/v1"}, "http"),
        ({"timeout_s": 0.0}, "timeout_s"),
        ({"retries": -1}, "retries"),
    ],
)
def test_unusable_config_is_refused(kw: dict[str, Any], match: str) -> None:
    with pytest.raises(LLMConfigError, match=match):
        OpenAIBackend(cfg("http://127.0.0.1:1/v1", **kw))


@pytest.mark.timeout(10)
@pytest.mark.parametrize(
    ("bound", "sent"),
    [
        (None, "Bearer sk-bound"),  # no binding: the caller's own config decides
        ("{url}", "Bearer sk-bound"),
        ("{url}/", "Bearer sk-bound"),  # a trailing slash is the same endpoint
        ("{url}/other", f"Bearer {NO_API_KEY}"),  # another path on the same host is not
        ("https://api.example.com/v1", f"Bearer {NO_API_KEY}"),
    ],
)
def test_a_key_goes_only_to_the_endpoints_it_is_bound_to(
    server: ChatServer, bound: str | None, sent: str
) -> None:
    endpoints = None if bound is None else [bound.format(url=server.url)]
    secrets = LLMSecrets(api_key="sk-bound", endpoints=endpoints)
    b = make_backend(cfg(server.url), secrets=secrets)
    try:
        b.complete(call())
    finally:
        b.close()
    assert server.seen[0].headers["authorization"] == sent


@pytest.mark.parametrize(
    ("url", "listed", "expected"),
    [
        ("http://127.0.0.1:8080/v1", ["HTTP://127.0.0.1:8080/v1/"], True),
        ("https://api.openai.com/v1", ["https://API.openai.com:443/v1"], True),
        ("http://127.0.0.1:8080/v1", ["http://127.0.0.1:8081/v1"], False),
        ("http://127.0.0.1:8080/v1", ["https://127.0.0.1:8080/v1"], False),
        ("http://127.0.0.1.evil.example/v1", ["http://127.0.0.1/v1"], False),
        ("http://user@127.0.0.1/v1", ["http://127.0.0.1/v1"], True),  # userinfo is no host
        ("http://127.0.0.1:notaport/v1", ["http://127.0.0.1/v1"], False),
        ("/v1", ["/v1"], False),  # no host: never matches
        ("http://127.0.0.1/v1", [], False),
    ],
)
def test_endpoint_listed(url: str, listed: list[str], expected: bool) -> None:
    assert endpoint_listed(url, listed) is expected


def test_openai_endpoint_reads_only_the_full_spec() -> None:
    from triplebus.llm import openai_endpoint

    assert openai_endpoint("openai:qwen@http://127.0.0.1:8077/v1") == (
        "qwen",
        "http://127.0.0.1:8077/v1",
    )
    for spec in ("openai:qwen", "openai:@http://127.0.0.1:1/v1", "rules", "replay:x@y", ""):
        assert openai_endpoint(spec) is None, spec
