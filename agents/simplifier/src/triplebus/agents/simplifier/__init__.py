"""Simplifier role: instruction + scene -> explicit minimal tasks.

Implicit references are resolved to real object names and long instructions split into
templated steps; what cannot be resolved is kept verbatim in `unresolved`.
"""

from __future__ import annotations

from collections.abc import Sequence

from triplebus.runtime import Bus, Handler, Node
from triplebus.runtime.llm import LLMClient, parse_simplifier
from triplebus.runtime.service import LLMRole, LLMRoleConfig, run_service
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
        reply = self.client.ask(req, version=self.prompt_version)
        answer = parse_simplifier(reply.text)
        return SimplifyResult(
            header=self.bus.header(parent=req),
            tasks=answer.tasks,
            unresolved=answer.unresolved,
            cannot=answer.cannot,
            model=f"{reply.backend}:{reply.model}",
        )


def _build(cfg: SimplifierConfig, node: Node) -> Handler:
    role = LLMRole(node, cfg, "simplifier")
    return Simplifier(node, role.client, cfg.prompt_version).handle


def main(argv: Sequence[str] | None = None) -> int:
    """`triplebus-simplifier --config FILE.toml [--set path=value ...]`."""
    return run_service("triplebus-simplifier", "simplifier", SimplifierConfig, _build, argv)
