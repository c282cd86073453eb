"""The summarizer process: its config, its request handler and its entry point."""

from __future__ import annotations

from collections.abc import Sequence

from triplebus.agents.summarizer.prompt import (
    CRITIC_PROMPT,
    PROMPT,
    parse_answer,
    parse_critic_answer,
)
from triplebus.llm import LLMClient, LLMRole, LLMRoleConfig
from triplebus.runtime import Bus, Handler, Node
from triplebus.runtime.service import run_service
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
                reply = self.client.ask(CRITIC_PROMPT, req, version=self.prompt_version)
                verdict = reply.parse(parse_critic_answer)
                return CritiqueResult(
                    header=self.bus.header(parent=req),
                    accept=verdict.accept,
                    reason=verdict.reason,
                    llm_usage=reply.usage(),
                )
        raise TypeError(
            f"the summarizer answers SummarizeRequest or CritiqueRequest, not {type(req).__name__}"
        )

    def _summarize(self, req: SummarizeRequest) -> SkillProposal:
        reply = self.client.ask(PROMPT, req, version=self.prompt_version)
        answer = reply.parse(parse_answer)  # gives the demonstration a content id
        return SkillProposal(
            header=self.bus.header(parent=req),
            api=answer.api,
            demo=answer.demo,
            reason=answer.reason,
            model=f"{reply.backend}:{reply.model}",
            llm_usage=reply.usage(),
        )


def _build(cfg: SummarizerConfig, node: Node) -> Handler:
    role = LLMRole(node, cfg, "summarizer")
    return Summarizer(node, role.client, cfg.prompt_version).handle


def main(argv: Sequence[str] | None = None) -> int:
    """`triplebus-summarizer --config FILE.toml [--set path=value ...]`."""
    return run_service("triplebus-summarizer", "summarizer", SummarizerConfig, _build, argv)
