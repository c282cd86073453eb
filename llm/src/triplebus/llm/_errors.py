"""Errors of the LLM layer.

    TriplebusError
    └── LLMError                   base of every LLM failure (a role turns it into an RpcError)
        ├── LLMConfigError         a model config / secret / prompt template cannot be used
        ├── LLMTimeout             no answer within the timeout, after the bounded retries
        ├── LLMHTTPError           the endpoint answered with an HTTP error status
        ├── LLMUnavailable         the endpoint could not be reached (refused, DNS, TLS, ...)
        ├── LLMMalformedResponse   an answer arrived but is not what was asked for
        │   └── LLMTruncated       the answer was cut off at its token budget
        ├── ReplayMiss             the replay log holds no answer for this prompt
        └── ReplayedError          the recorded call had failed, and replay repeats the failure

Every error carries `expected`, `got` and `hint` (what to do next) as attributes, and says
all three in its message, so a log line alone tells the operator how to proceed.
`retryable` says whether trying the same call again can help.
"""

from __future__ import annotations

import re

from triplebus.runtime.errors import ConfigError, TriplebusError
from triplebus.schemas import LLMUsage

__all__ = [
    "LLMConfigError",
    "LLMError",
    "LLMHTTPError",
    "LLMMalformedResponse",
    "LLMTimeout",
    "LLMTruncated",
    "LLMUnavailable",
    "ReplayMiss",
    "ReplayedError",
]

_PREVIEW = 300


def preview(text: str, limit: int = _PREVIEW) -> str:
    """`text` shortened to `limit` characters for an error message (newlines kept visible)."""
    flat = text.replace("\n", "\\n")
    return flat if len(flat) <= limit else flat[:limit] + f"... ({len(text)} chars)"


class LLMError(TriplebusError):
    """Base of every LLM failure.

    Attributes:
        expected: what the caller needed.
        got: what arrived instead (shortened).
        hint: what to do next.
        retryable: whether the same call may succeed if tried again.
    """

    retryable: bool = False

    def __init__(self, summary: str, *, expected: str, got: str, hint: str) -> None:
        super().__init__(f"{summary}: expected {expected}, got {got}. {hint}")
        self.summary = summary
        self.expected = expected
        self.got = got
        self.hint = hint
        # What the failed request cost (set by `LLMClient.ask`, added to by the role), so a
        # role that asks again, and the error reply of a role that gives up, still account
        # for the calls that came to nothing.
        self.usage = LLMUsage()


class LLMConfigError(LLMError, ConfigError):
    """A model config, secret or prompt template cannot be used as given."""


class LLMTimeout(LLMError):
    """The endpoint did not answer within `timeout_s`, on every one of `attempts` tries."""

    retryable = True

    def __init__(self, *, url: str, model: str, timeout_s: float, attempts: int) -> None:
        super().__init__(
            f"LLM call to {url} (model {model!r}) timed out",
            expected=f"an answer within {timeout_s:.3g} s",
            got=f"no answer in {attempts} attempt(s)",
            hint="The server may be overloaded or the model slow: raise `timeout_s`, lower "
            "`max_tokens`, or point the role at a faster endpoint (`triplebus swap`).",
        )
        self.url, self.model, self.timeout_s, self.attempts = url, model, timeout_s, attempts


class LLMHTTPError(LLMError):
    """The endpoint answered with HTTP `status`; `body` is the (shortened) response body."""

    def __init__(self, *, url: str, model: str, status: int, body: str, attempts: int) -> None:
        if status in (401, 403):
            hint = "Check the API key (the `api_key` or `env_file` of the role's secrets)."
        elif status == 404:
            hint = (
                "Check `base_url` (it usually ends in /v1) and that the server serves "
                f"model {model!r} (GET {url.rstrip('/')}/models lists them)."
            )
        elif status in (400, 422):
            hint = (
                "The server rejected the request: check `max_tokens` against the model's "
                "context, and turn `json_schema` off if the server lacks structured output."
            )
        elif status == 429 or status >= 500:
            hint = "The server is overloaded or failing: retry later or swap to another endpoint."
        else:
            hint = "See the body for the server's reason."
        super().__init__(
            f"LLM endpoint {url} answered HTTP {status} after {attempts} attempt(s)",
            expected="HTTP 200 with a chat completion",
            got=f"HTTP {status}: {preview(body)}",
            hint=hint,
        )
        self.url, self.model, self.status, self.body, self.attempts = (
            url,
            model,
            status,
            body,
            attempts,
        )
        self.retryable = status == 408 or status == 429 or status >= 500


class LLMUnavailable(LLMError):
    """The endpoint could not be reached at all."""

    retryable = True

    def __init__(self, *, url: str, model: str, reason: str, attempts: int) -> None:
        super().__init__(
            f"LLM endpoint {url} (model {model!r}) is unreachable",
            expected="a server accepting connections",
            got=f"{reason} (in {attempts} attempt(s))",
            hint="Start the server (vLLM, SGLang, llama.cpp, Ollama) or fix `base_url`; "
            "`triplebus swap` can move the role to another backend meanwhile.",
        )
        self.url, self.model, self.reason, self.attempts = url, model, reason, attempts


class LLMMalformedResponse(LLMError):
    """An answer arrived but cannot be used: not a chat completion, or not the asked format."""

    def __init__(self, *, what: str, expected: str, got: str, hint: str) -> None:
        super().__init__(f"malformed {what}", expected=expected, got=preview(got), hint=hint)
        self.what = what
        self.raw = got


class LLMTruncated(LLMMalformedResponse):
    """The answer stopped at its token budget (`finish_reason = "length"`).

    `LLMClient.ask` asks once more with a larger budget before this reaches a role.

    Attributes:
        max_tokens: the budget the answer ran into.
        repeating: the cut-off text ends in the same lines three times over (`repeats_at_end`),
            so the role can tell the model it was looping rather than too long. A replay
            passes the recorded decision, so a later change of the test cannot change the
            feedback a recorded run gave.
        prompt_tokens, completion_tokens: what the server reported for the call (0: nothing).
    """

    def __init__(
        self,
        *,
        model: str,
        max_tokens: int,
        got: str,
        prompt_tokens: int = 0,
        completion_tokens: int = 0,
        repeating: bool | None = None,
    ) -> None:
        self.repeating = repeats_at_end(got) if repeating is None else repeating
        super().__init__(
            what=f"answer of model {model!r}",
            expected=f"a complete answer within max_tokens={max_tokens}",
            got=got,
            hint=f"The answer {LOOPING} until it was cut off: try another prompt version or model."
            if self.repeating
            else "The answer was cut off: raise `max_tokens` in the role's model config.",
        )
        self.max_tokens = max_tokens
        self.prompt_tokens, self.completion_tokens = prompt_tokens, completion_tokens


LOOPING = "repeated the same lines"
"""How an `LLMTruncated` message says the answer was looping (a replay reads it back)."""

# A step number at the start of a line: "26. ", "# 26) ", "- 26. ", "### 26: ", "Step 26: ",
# "**26.** ". A looping model keeps counting, so the number is masked before comparing.
_COUNTER = re.compile(r"^[-*#>\s]*(?:step\s*)?\**\d+[.):]\**\s", re.IGNORECASE)
_WORD = re.compile(r"\w")


def repeats_at_end(text: str, *, times: int = 3, max_period: int = 60) -> bool:
    """Whether `text`, cut off mid-answer, ends in one block of lines repeated `times` times.

    Lines are compared stripped, with a leading step number masked; other digits count
    (`block1` is not `block2`). Blank lines, lines without a word character (closing brackets,
    fences) and an unfinished last line are left out. Qwen 1.5B, looping, wrote the same three
    steps until its 2,048-token budget ran out (163 s); a program that does one thing three
    times in a row is the rare case this also flags.
    """
    raw = text.splitlines()
    if raw and not text.endswith("\n"):
        raw = raw[:-1]  # cut off mid-line
    lines = [_COUNTER.sub("#. ", ln.strip()) for ln in raw]
    lines = [ln for ln in lines if _WORD.search(ln)]
    for period in range(1, max_period + 1):
        if len(lines) < times * period:
            break
        tail = lines[-period:]
        if all(lines[-(k + 1) * period : len(lines) - k * period] == tail for k in range(times)):
            return True
    return False


class ReplayMiss(LLMError):
    """The replay log has no (more) recorded answer for this role and prompt."""

    def __init__(self, *, role: str, digest: str, prompt_preview: str, detail: str) -> None:
        super().__init__(
            f"replay log has no answer for role {role!r}, prompt {digest}",
            expected="a recorded LLMExchange with this role and exactly this prompt",
            got=f"{detail}; prompt starts {prompt_preview!r}",
            hint="The episode diverged from the recording (other prompt version, scene, "
            "library or code): re-record with a live backend, or replay the same inputs.",
        )
        self.role, self.digest, self.prompt_preview, self.detail = (
            role,
            digest,
            prompt_preview,
            detail,
        )


class ReplayedError(LLMError):
    """The recorded call for this prompt had failed; replay repeats the recorded failure."""

    def __init__(self, *, role: str, digest: str, recorded_error: str) -> None:
        super().__init__(
            f"recorded LLM call of role {role!r} (prompt {digest}) had failed",
            expected="a recorded answer",
            got=f"the recorded error {preview(recorded_error)!r}",
            hint="This is what happened in the recorded episode; replay with "
            "`skip_errors=True` to answer from the next successful exchange instead.",
        )
        self.role, self.digest, self.recorded_error = role, digest, recorded_error
