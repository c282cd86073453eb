"""The `rules` backend: the offline planner (`triplebus.planner`) behind the backend interface.

The planner answers from the typed request only and never sees a task's reference code or
goal; its text goes through the same role parsers as a model's.
"""

from __future__ import annotations

import time

from triplebus.llm._types import LLMCall, LLMReply
from triplebus.runtime.errors import TriplebusError
from triplebus.schemas import (
    CritiqueRequest,
    ModelConfig,
    SimplifyRequest,
    SolveRequest,
    SummarizeRequest,
)

__all__ = ["RulesBackend", "RulesBackendError"]

_REQUESTS = {
    "simplifier": SimplifyRequest,
    "solver": SolveRequest,
    "summarizer": SummarizeRequest,
    "critic": CritiqueRequest,
}


class RulesBackendError(TriplebusError):
    """The rules backend got a call it cannot answer (an unknown role or a missing request)."""


class RulesBackend:
    """Deterministic offline planner behind the `LLMBackend` interface.

    Args:
        model: The label every reply carries (e.g. "rules-v1"), so results are never mistaken
            for a model's; a `ModelConfig` may be passed instead (its `model` is used, and
            "rules-v1" when it names no model).
    """

    name = "rules"

    def __init__(self, model: str | ModelConfig = "rules-v1") -> None:
        label = model.model if isinstance(model, ModelConfig) else model
        self.model = label or "rules-v1"

    def complete(self, call: LLMCall) -> LLMReply:
        """Answer one role call from its typed `request`.

        Raises:
            RulesBackendError: `call.request` is missing or does not fit `call.role`.
        """
        # Imported on first use: roles that run a model never load the planner.
        from triplebus import planner

        t0 = time.perf_counter()
        req = call.request
        expected = _REQUESTS.get(call.role)
        if expected is None or not isinstance(req, expected):
            raise RulesBackendError(
                f"the rules backend answers from the typed request: role {call.role!r} "
                f"with {type(req).__name__} is not supported; expected simplifier/"
                "SimplifyRequest, solver/SolveRequest, summarizer/SummarizeRequest or "
                "critic/CritiqueRequest. Pass `request=` when building the LLMCall."
            )
        text = planner.answer(req)
        return LLMReply(
            text=text, model=self.model, backend=self.name, latency_s=time.perf_counter() - t0
        )
