"""`openai` backend: any OpenAI-compatible chat-completions endpoint.

vLLM, SGLang, llama.cpp server, Ollama and OpenAI itself all speak this protocol. The
`openai` package builds and sends the request; retries, backoff and the decoding of the
answer are done here, so they are typed, bounded and testable: the client's own retries are
off (`max_retries=0`) and the raw body is decoded with msgspec into the few fields we use.

Bound on one `complete` call: `timeout_s * (retries + 1) + retries * backoff_max_s`.
`timeout_s` applies to each phase of an attempt (connect, each read, write), which is the
whole attempt for a server that sends its answer in one piece, as non-streaming servers do.
"""

from __future__ import annotations

import logging
import math
import re
import time
from collections.abc import Callable
from types import TracebackType
from typing import Any

import msgspec
import openai
from openai.types.chat import (
    ChatCompletionAssistantMessageParam,
    ChatCompletionMessageParam,
    ChatCompletionSystemMessageParam,
    ChatCompletionUserMessageParam,
)
from triplebus.llm._errors import (
    LLMConfigError,
    LLMHTTPError,
    LLMMalformedResponse,
    LLMTimeout,
    LLMTruncated,
    LLMUnavailable,
)
from triplebus.llm._secrets import NO_API_KEY, LLMSecrets, endpoint_listed, resolve_api_key
from triplebus.llm._types import LLMCall, LLMReply
from triplebus.schemas import ChatMessage, ModelConfig

__all__ = ["DEFAULT_BASE_URL", "OpenAIBackend", "RetryPolicy"]

log = logging.getLogger("triplebus.llm.openai")

DEFAULT_BASE_URL = "https://api.openai.com/v1"
"""Used when a config leaves `base_url` empty (set explicitly, so the openai client never
takes it from OPENAI_BASE_URL behind the config's back)."""

# call.params keys that map onto first-class request fields; anything else goes into the
# body verbatim (`extra_body`), which is how vLLM/SGLang-specific knobs (top_k, min_p,
# repetition_penalty, ...) get through.
_CONFIG_PARAMS = ("temperature", "max_tokens")


class RetryPolicy(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Bounded retries with exponential backoff.

    Attempt n (1-based) that fails with a retryable error is followed by a pause of
    `min(backoff_max_s, backoff_s * 2**(n-1))`, or the server's Retry-After if that is
    longer but still within `backoff_max_s`.
    """

    retries: int = 2
    backoff_s: float = 0.5
    backoff_max_s: float = 8.0

    def delay(self, attempt: int, retry_after_s: float | None = None) -> float:
        """Pause after failed attempt `attempt` (1-based)."""
        d = min(self.backoff_max_s, math.ldexp(self.backoff_s, attempt - 1))
        if retry_after_s is not None and retry_after_s > d:
            d = min(self.backoff_max_s, retry_after_s)
        return max(0.0, d)

    def max_total_s(self, timeout_s: float) -> float:
        """Worst-case duration of one call under this policy (the no-hang guarantee)."""
        return timeout_s * (self.retries + 1) + sum(
            self.delay(n, retry_after_s=self.backoff_max_s) for n in range(1, self.retries + 1)
        )


class _Message(msgspec.Struct):
    content: str | None = None
    refusal: str | None = None


class _Choice(msgspec.Struct):
    message: _Message
    finish_reason: str | None = None


class _Usage(msgspec.Struct):
    prompt_tokens: int = 0
    completion_tokens: int = 0


class _Completion(msgspec.Struct):
    choices: list[_Choice]
    model: str = ""
    usage: _Usage | None = None


_completion_decoder = msgspec.json.Decoder(_Completion)


class _Retryable(Exception):
    """Internal: one attempt failed in a way that another attempt may fix."""

    def __init__(self, final: Exception, retry_after_s: float | None = None) -> None:
        super().__init__(str(final))
        self.final = final
        self.retry_after_s = retry_after_s


class OpenAIBackend:
    """A chat-completions client for one `ModelConfig` (thread-safe; calls may overlap).

    Args:
        cfg: the role's model config (`backend="openai"`); an empty `base_url` means OpenAI.
        api_key: the key sent as `Authorization: Bearer`; see `from_config` to load it.
        retry: retry policy; defaults to `cfg.retries` retries with 0.5 s .. 8 s backoff.
        sleep: how to pause between attempts (tests pass a recorder).

    Raises:
        LLMConfigError: `base_url` is not http(s), or `timeout_s` / `retries` is out of range.
    """

    name = "openai"

    def __init__(
        self,
        cfg: ModelConfig,
        *,
        api_key: str = NO_API_KEY,
        retry: RetryPolicy | None = None,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.cfg = cfg
        self.model = cfg.model
        self.base_url = cfg.base_url or DEFAULT_BASE_URL
        _validate(cfg, self.base_url)
        self.retry = retry if retry is not None else RetryPolicy(retries=max(0, cfg.retries))
        self._sleep = sleep
        self._client = openai.OpenAI(
            base_url=self.base_url,
            api_key=api_key or NO_API_KEY,
            timeout=cfg.timeout_s,
            max_retries=0,
        )

    @classmethod
    def from_config(
        cls,
        cfg: ModelConfig,
        secrets: LLMSecrets | None = None,
        *,
        retry: RetryPolicy | None = None,
    ) -> OpenAIBackend:
        """Build a backend, taking the API key from `secrets` (see `resolve_api_key`), sent
        only if the config's endpoint is one the key is bound to (`LLMSecrets.endpoints`).

        Raises:
            LLMConfigError: the secrets' env file is unreadable or lacks the key.
        """
        base_url = cfg.base_url or DEFAULT_BASE_URL
        bound = secrets.endpoints if secrets is not None else None
        if bound is not None and not endpoint_listed(base_url, bound):
            if secrets is not None and (secrets.api_key or secrets.env_file):
                log.warning(
                    "the API key is not sent to %s: it is bound to %s",
                    base_url,
                    ", ".join(bound) or "no endpoint",
                )
            return cls(cfg, api_key=NO_API_KEY, retry=retry)
        return cls(cfg, api_key=resolve_api_key(secrets), retry=retry)

    def close(self) -> None:
        """Close the HTTP connection pool (idempotent)."""
        self._client.close()

    def __enter__(self) -> OpenAIBackend:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def request_body(self, call: LLMCall) -> dict[str, Any]:
        """The JSON fields this backend sends for `call` (besides `model` and `messages`)."""
        body: dict[str, Any] = {
            "temperature": call.params.get("temperature", self.cfg.temperature),
            "max_tokens": call.params.get("max_tokens", self.cfg.max_tokens),
        }
        if self.cfg.stop:
            body["stop"] = list(self.cfg.stop)  # a call's own `stop` param replaces these
        body.update({k: v for k, v in call.params.items() if k not in _CONFIG_PARAMS})
        if self.cfg.json_schema and call.response_schema is not None:
            if self.cfg.json_format == "json_object":
                # llama.cpp's servers constrain decoding with this form (a grammar built from
                # the schema) and refuse OpenAI's `json_schema` form with HTTP 500.
                body["response_format"] = {"type": "json_object", "schema": call.response_schema}
                return body
            body["response_format"] = {
                "type": "json_schema",
                "json_schema": {
                    "name": _schema_name(call.response_schema, call.role),
                    "schema": call.response_schema,
                    "strict": True,
                },
            }
        return body

    def complete(self, call: LLMCall) -> LLMReply:
        """Send `call` and return the first choice's text.

        Raises:
            LLMTimeout: every attempt timed out.
            LLMUnavailable: every attempt failed to connect.
            LLMHTTPError: a non-retryable status, or a retryable one on the last attempt.
            LLMMalformedResponse: the body is not a usable chat completion (not retried:
                a server that sends garbage once usually does so again).
        """
        t0 = time.monotonic()
        attempts = self.retry.retries + 1
        for attempt in range(1, attempts + 1):
            try:
                text, model, usage = self._attempt(call, attempt)
            except _Retryable as r:
                if attempt == attempts:
                    raise r.final from r.final.__cause__
                self._sleep(self.retry.delay(attempt, r.retry_after_s))
                continue
            return LLMReply(
                text=text,
                model=model or self.model,
                backend=self.name,
                latency_s=time.monotonic() - t0,
                prompt_tokens=usage.prompt_tokens if usage else 0,
                completion_tokens=usage.completion_tokens if usage else 0,
            )
        raise AssertionError("unreachable: the loop returns or raises")  # pragma: no cover

    def _attempt(self, call: LLMCall, attempt: int) -> tuple[str, str, _Usage | None]:
        body = self.request_body(call)
        extra = {k: v for k, v in body.items() if k not in ("temperature", "max_tokens")}
        try:
            raw = self._client.chat.completions.with_raw_response.create(
                model=self.model,
                messages=[_to_openai(m) for m in call.messages],
                temperature=body["temperature"],
                max_tokens=body["max_tokens"],
                extra_body=extra or None,
            )
        except openai.APITimeoutError as e:
            err: Exception = LLMTimeout(
                url=self.base_url, model=self.model, timeout_s=self.cfg.timeout_s, attempts=attempt
            )
            err.__cause__ = e
            raise _Retryable(err) from e
        except openai.APIConnectionError as e:
            err = LLMUnavailable(
                url=self.base_url, model=self.model, reason=_reason(e), attempts=attempt
            )
            err.__cause__ = e
            raise _Retryable(err) from e
        except openai.APIStatusError as e:
            http = LLMHTTPError(
                url=self.base_url,
                model=self.model,
                status=e.status_code,
                body=_body_text(e),
                attempts=attempt,
            )
            if not http.retryable:
                raise http from e
            http.__cause__ = e
            raise _Retryable(http, _retry_after(e)) from e
        return self._decode(raw.http_response.content, body["max_tokens"])

    def _decode(self, content: bytes, max_tokens: int) -> tuple[str, str, _Usage | None]:
        text = content.decode("utf-8", errors="replace")
        try:
            completion = _completion_decoder.decode(content)
        except msgspec.DecodeError as e:
            raise LLMMalformedResponse(
                what=f"chat completion from {self.base_url}",
                expected="a JSON chat completion with a non-empty `choices` list",
                got=f"{text} ({e})",
                hint="Check that `base_url` points at an OpenAI-compatible /v1 endpoint "
                "(not a web page or a proxy error page).",
            ) from e
        if not completion.choices:
            raise LLMMalformedResponse(
                what=f"chat completion from {self.base_url}",
                expected="at least one choice",
                got=text,
                hint="The server returned no choices; check its logs for the reason.",
            )
        choice = completion.choices[0]
        if choice.message.content is None:
            refusal = choice.message.refusal
            raise LLMMalformedResponse(
                what=f"chat completion from {self.base_url}",
                expected="a message with text content",
                got=f"refusal {refusal!r}" if refusal else text,
                hint="The model refused or answered with a tool call; rephrase or swap models.",
            )
        if choice.finish_reason == "length":
            used = completion.usage
            raise LLMTruncated(
                model=self.model,
                max_tokens=max_tokens,
                got=choice.message.content,
                prompt_tokens=used.prompt_tokens if used else 0,
                completion_tokens=used.completion_tokens if used else 0,
            )
        return choice.message.content, completion.model, completion.usage


def _validate(cfg: ModelConfig, base_url: str) -> None:
    problem = ""
    if not base_url.startswith(("http://", "https://")):
        problem, got = "base_url must be an http(s) URL", repr(base_url)
    elif not cfg.timeout_s > 0:
        problem, got = "timeout_s must be > 0 (no call may wait forever)", repr(cfg.timeout_s)
    elif cfg.retries < 0:
        problem, got = "retries must be >= 0", repr(cfg.retries)
    if problem:
        raise LLMConfigError(
            "unusable openai model config",
            expected=problem,
            got=got,
            hint='Fix the role\'s model config, e.g. base_url = "http://127.0.0.1:8000/v1".',
        )


def _to_openai(m: ChatMessage) -> ChatCompletionMessageParam:
    match m.role:
        case "system":
            return ChatCompletionSystemMessageParam(role="system", content=m.content)
        case "user":
            return ChatCompletionUserMessageParam(role="user", content=m.content)
        case "assistant":
            return ChatCompletionAssistantMessageParam(role="assistant", content=m.content)


def _schema_name(schema: dict[str, Any], role: str) -> str:
    # OpenAI requires ^[a-zA-Z0-9_-]{1,64}$ for the schema name.
    title = schema.get("title")
    name = title if isinstance(title, str) and title else f"triplebus_{role}"
    return re.sub(r"[^a-zA-Z0-9_-]", "_", name)[:64]


def _reason(e: openai.APIConnectionError) -> str:
    cause = e.__cause__
    return f"{type(cause).__name__}: {cause}" if cause is not None else str(e)


def _body_text(e: openai.APIStatusError) -> str:
    # Non-streaming requests read the whole body before raising, so `.text` is available.
    return e.response.text


def _retry_after(e: openai.APIStatusError) -> float | None:
    value = e.response.headers.get("retry-after")
    if value is None:
        return None
    try:
        return float(value)
    except ValueError:
        return None  # an HTTP date: rare from LLM servers, and our own backoff is bounded
