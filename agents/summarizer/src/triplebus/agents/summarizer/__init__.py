"""Summarizer role: successful code + minimal tasks -> a new higher-level API (built only from
existing APIs) and a demonstration using it. Also answers critic requests, the optional
second opinion the supervisor asks for before a skill enters the library.
"""

from __future__ import annotations

from collections.abc import Sequence

from triplebus.runtime import Bus, Handler, Node
from triplebus.runtime.llm import LLMClient, parse_critic, parse_summarizer
from triplebus.runtime.service import LLMRole, LLMRoleConfig, run_service
from triplebus.schemas import (
    CritiqueRequest,
    CritiqueResult,
    Message,
    SkillProposal,
    SummarizeRequest,
)

__all__ = ["Summarizer", "SummarizerConfig", "main"]


class SummarizerConfig(LLMRoleConfig, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Config of a summarizer process (see `LLMRoleConfig`)."""


class Summarizer:
    """Pure handler for `SummarizeRequest` -> `SkillProposal` and `CritiqueRequest` -> verdict."""

    def __init__(self, bus: Bus, client: LLMClient, prompt_version: str = "v1") -> None:
        self.bus, self.client, self.prompt_version = bus, client, prompt_version

    def handle(self, req: Message) -> Message:
        match req:
            case SummarizeRequest():
                return self._summarize(req)
            case CritiqueRequest():
                reply = self.client.ask(req, role="critic", version=self.prompt_version)
                verdict = parse_critic(reply.text)
                return CritiqueResult(
                    header=self.bus.header(parent=req), accept=verdict.accept, reason=verdict.reason
                )
        raise TypeError(
            f"the summarizer answers SummarizeRequest or CritiqueRequest, not {type(req).__name__}"
        )

    def _summarize(self, req: SummarizeRequest) -> SkillProposal:
        reply = self.client.ask(req, version=self.prompt_version)
        answer = parse_summarizer(reply.text)  # gives the demonstration a content id
        return SkillProposal(
            header=self.bus.header(parent=req),
            api=answer.api,
            demo=answer.demo,
            reason=answer.reason,
            model=f"{reply.backend}:{reply.model}",
        )


def _build(cfg: SummarizerConfig, node: Node) -> Handler:
    role = LLMRole(node, cfg, "summarizer")
    return Summarizer(node, role.client, cfg.prompt_version).handle


def main(argv: Sequence[str] | None = None) -> int:
    """`triplebus-summarizer --config FILE.toml [--set path=value ...]`."""
    return run_service("triplebus-summarizer", "summarizer", SummarizerConfig, _build, argv)
