"""The simplifier process: its config, its request handler and its entry point."""

from __future__ import annotations

from collections.abc import Sequence

from triplebus.agents.simplifier.prompt import PROMPT, parse_answer
from triplebus.llm import LLMClient, LLMRole, LLMRoleConfig
from triplebus.runtime import Bus, Handler, Node
from triplebus.runtime.service import run_service
from triplebus.schemas import SimplifyRequest, SimplifyResult

__all__ = ["Simplifier", "SimplifierConfig", "main"]


class SimplifierConfig(LLMRoleConfig, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Config of a simplifier process (see `LLMRoleConfig`)."""


class Simplifier:
    """Pure handler: `SimplifyRequest` in, `SimplifyResult` out.

    Raises (as an `RpcError` reply on the bus):
        LLMError: the model failed or answered something that is not the expected JSON.
    """

    def __init__(self, bus: Bus, client: LLMClient, prompt_version: str = "v1") -> None:
        self.bus, self.client, self.prompt_version = bus, client, prompt_version

    def handle(self, req: SimplifyRequest) -> SimplifyResult:
        reply = self.client.ask(PROMPT, req, version=self.prompt_version)
        answer = reply.parse(parse_answer)
        return SimplifyResult(
            header=self.bus.header(parent=req),
            tasks=answer.tasks,
            unresolved=answer.unresolved,
            cannot=answer.cannot,
            model=f"{reply.backend}:{reply.model}",
            llm_usage=reply.usage(),
        )


def _build(cfg: SimplifierConfig, node: Node) -> Handler:
    role = LLMRole(node, cfg, "simplifier")
    return Simplifier(node, role.client, cfg.prompt_version).handle


def main(argv: Sequence[str] | None = None) -> int:
    """`triplebus-simplifier --config FILE.toml [--set path=value ...]`."""
    return run_service("triplebus-simplifier", "simplifier", SimplifierConfig, _build, argv)
