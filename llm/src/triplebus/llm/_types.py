"""Types shared by every LLM backend: the call a role makes and the reply it gets."""

from __future__ import annotations

from typing import Any, Protocol

import msgspec
from triplebus.schemas import ChatMessage, Message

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
    """A backend's answer: the text the role parses, and who produced it."""

    text: str
    model: str
    backend: str
    latency_s: float = 0.0
    prompt_tokens: int = 0
    completion_tokens: int = 0


class LLMBackend(Protocol):
    """What a role needs from a model: a name, a model label and `complete`."""

    name: str
    model: str

    def complete(self, call: LLMCall) -> LLMReply: ...
