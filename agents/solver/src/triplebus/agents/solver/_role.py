"""The solver process: its config, its request handler and its entry point."""

from __future__ import annotations

from collections.abc import Sequence

import msgspec
from triplebus.agents.solver.prompt import PROMPT, parse_answer
from triplebus.llm import (
    LLMClient,
    LLMError,
    LLMMalformedResponse,
    LLMRole,
    LLMRoleConfig,
    LLMTruncated,
)
from triplebus.policy.api import BUILTIN_API_NAMES, ENCAPSULATED_API_NAMES
from triplebus.policy.check import check_code
from triplebus.runtime import Bus, Handler, Node
from triplebus.runtime.service import run_service
from triplebus.schemas import LLMUsage, SolveRequest, SolveResult

__all__ = ["Solver", "SolverConfig", "main"]


class SolverConfig(LLMRoleConfig, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Config of a solver process.

    Attributes:
        check_attempts: generations allowed per request while the static check refuses code.
    """

    check_attempts: int = 2


class Solver:
    """Pure handler: `SolveRequest` in, `SolveResult` out (code already statically checked)."""

    def __init__(
        self, bus: Bus, client: LLMClient, prompt_version: str = "v1", check_attempts: int = 2
    ) -> None:
        self.bus, self.client = bus, client
        self.prompt_version, self.check_attempts = prompt_version, max(1, check_attempts)

    def handle(self, req: SolveRequest) -> SolveResult:
        api_names = (BUILTIN_API_NAMES - ENCAPSULATED_API_NAMES) | {a.name for a in req.apis}
        current = req
        version = req.prompt_version or self.prompt_version  # a method may pick its prompt
        usage = LLMUsage()
        for attempt in range(self.check_attempts):
            try:
                reply = self.client.ask(PROMPT, current, version=version)
                usage += reply.usage()  # a refused generation's call counts too
                answer = parse_answer(reply.text)
            except LLMMalformedResponse as unusable:
                usage += unusable.usage  # cut off or refused: the calls still cost their time
                if attempt == self.check_attempts - 1:
                    unusable.usage = usage  # the error reply reports every call of the request
                    raise
                # Say what was wrong with the answer, as with the check's refusals below, after
                # whatever the supervisor's feedback already said.
                current = msgspec.structs.replace(
                    req, feedback=_joined(req.feedback, _to_model(unusable)), attempt=req.attempt
                )
                continue
            except LLMError as failed:  # the endpoint failed: the earlier attempts cost too
                failed.usage = usage + failed.usage
                raise
            violations = check_code(answer.code, api_names=api_names)
            if not violations or attempt == self.check_attempts - 1:
                break
            # Feed the refusal back like an execution error, keeping the original request.
            current = msgspec.structs.replace(
                req,
                previous_code=answer.code,
                feedback="The static check refused the code: "
                + "; ".join(str(v) for v in violations),
                attempt=req.attempt,
            )
        return SolveResult(
            header=self.bus.header(parent=req),
            code=answer.code,
            thought=answer.thought,
            model=f"{reply.backend}:{reply.model}",
            llm_usage=usage,
        )


def _to_model(unusable: LLMMalformedResponse) -> str:
    """What was wrong with an answer, in words for the model (the errors' hints are for the
    operator: "raise `max_tokens`")."""
    if isinstance(unusable, LLMTruncated) and unusable.repeating:
        what = "it repeated the same steps over and over until it was cut off"
    elif isinstance(unusable, LLMTruncated):
        what = "it was too long and was cut off before the program ended"
    else:
        what = f"{unusable.summary}: expected {unusable.expected}"
    return (
        f"Your last answer could not be used ({what}). Answer with at most a few sentences, "
        "then the whole program in one ```python block."
    )


def _joined(*parts: str) -> str:
    return "\n".join(p for p in parts if p.strip())


def _build(cfg: SolverConfig, node: Node) -> Handler:
    role = LLMRole(node, cfg, "solver")
    return Solver(node, role.client, cfg.prompt_version, cfg.check_attempts).handle


def main(argv: Sequence[str] | None = None) -> int:
    """`triplebus-solver --config FILE.toml [--set path=value ...]`."""
    return run_service("triplebus-solver", "solver", SolverConfig, _build, argv)
