"""Types shared by every LLM backend: the call a role makes and the reply it gets."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, TypeVar

import msgspec
from triplebus.llm._errors import LLMError
from triplebus.schemas import ChatMessage, LLMUsage, Message

T = TypeVar("T")

__all__ = ["LLMBackend", "LLMCall", "LLMReply"]


class LLMCall(msgspec.Struct, frozen=True, kw_only=True):
    """One request to a backend.

    `role` is "simplifier" | "solver" | "summarizer" | "critic". `messages` is the rendered
    prompt; `request` is the typed request the role is answering (SimplifyRequest,
    SolveRequest, SummarizeRequest, CritiqueRequest), which structured backends such as
    `rules` read instead of the text.
    """

    role: str
    messages: list[ChatMessage]
    request: Message | None = None
    params: dict[str, Any] = {}
    response_schema: dict[str, Any] | None = None


class LLMReply(msgspec.Struct, frozen=True, kw_only=True):
    """A backend's answer: the text the role parses, and who produced it.

    `latency_s` of a reply from `LLMClient` is the call's wall time as the client measured it
    (the same figure its `LLMExchange` records), whatever the backend put there. `calls` is
    the number of model calls behind it: 2 when `LLMClient.ask` asked again after a cut-off
    answer (`latency_s` then covers both; the tokens are the second call's, a failed call
    reports none).
    """

    text: str
    model: str
    backend: str
    latency_s: float = 0.0
    prompt_tokens: int = 0
    completion_tokens: int = 0
    calls: int = 1

    def usage(self) -> LLMUsage:
        """This reply's calls as an `LLMUsage` (role results carry the sum of their calls')."""
        return LLMUsage(
            calls=self.calls,
            latency_s=self.latency_s,
            prompt_tokens=self.prompt_tokens,
            completion_tokens=self.completion_tokens,
        )

    def parse(self, parser: Callable[[str], T]) -> T:
        """`parser(self.text)`; an `LLMError` it raises (an answer the role cannot use) is
        charged with this reply's calls, so the role's error reply still reports them."""
        try:
            return parser(self.text)
        except LLMError as exc:
            exc.usage = self.usage() + exc.usage
            raise


class LLMBackend(Protocol):
    """What a role needs from a model: a name, a model label and `complete`."""

    name: str
    model: str

    def complete(self, call: LLMCall) -> LLMReply: ...
