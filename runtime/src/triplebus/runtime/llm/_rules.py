"""The `rules` backend: a deterministic planner with no model, so triplebus runs offline.

It answers each role from the typed request only (instruction, scene observation, minimal
tasks, API docs, feedback) and never sees a task's reference code or goal. Its replies use
exactly the text formats the roles parse from any model:

- simplifier: `{"tasks": [...], "unresolved": [...], "cannot": ""}`
- solver: a short thought, then one ```python fenced block
- summarizer: `{"api": {name, signature, doc, source}, "demo": {task, thought, code}}` or
  `{"api": null, "demo": null, "reason": "..."}`
- critic: `{"accept": bool, "reason": "..."}`
"""

from __future__ import annotations

import json
import time

from triplebus.runtime.errors import TriplebusError
from triplebus.runtime.llm._rules_scene import MassSelector, Scene
from triplebus.runtime.llm._rules_solve import solve
from triplebus.runtime.llm._rules_summarize import critique, summarize
from triplebus.runtime.llm._rules_tasks import Action, Report, SenseMass, parse_instruction
from triplebus.runtime.llm._types import LLMCall, LLMReply
from triplebus.schemas import (
    CritiqueRequest,
    ModelConfig,
    SimplifyRequest,
    SolveRequest,
    SummarizeRequest,
)

__all__ = ["RulesBackend", "RulesBackendError"]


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
        t0 = time.perf_counter()
        req = call.request
        match call.role, req:
            case "simplifier", SimplifyRequest():
                text = self._simplify(req)
            case "solver", SolveRequest():
                text = self._solve(req)
            case "summarizer", SummarizeRequest():
                text = json.dumps(summarize(req))
            case "critic", CritiqueRequest():
                text = json.dumps(critique(req))
            case _:
                raise RulesBackendError(
                    f"the rules backend answers from the typed request: role {call.role!r} "
                    f"with {type(req).__name__} is not supported; expected simplifier/"
                    "SimplifyRequest, solver/SolveRequest, summarizer/SummarizeRequest or "
                    "critic/CritiqueRequest. Pass `request=` when building the LLMCall."
                )
        return LLMReply(
            text=text, model=self.model, backend=self.name, latency_s=time.perf_counter() - t0
        )

    def _simplify(self, req: SimplifyRequest) -> str:
        scene = Scene.from_observation(req.scene)
        p = parse_instruction(req.instruction, scene)
        tasks: list[str] = []
        sensed: set[tuple[str, ...]] = set()
        for a in p.actions:
            # Name the sensing step explicitly, so any solver knows masses must be measured.
            for sel in _selectors(a):
                if sel.names not in sensed:
                    sensed.add(sel.names)
                    tasks.append(SenseMass(sel.names).text())
            tasks.append(a.text())
        cannot = ""
        if not tasks:
            why = "; ".join(p.reasons) or "no known action in the instruction"
            cannot = f"cannot do this: {why}"
            tasks = [Report(cannot).text()]
        elif p.unresolved:
            # Doing only part of what was asked would be a guess at the user's intent.
            why = "; ".join(p.reasons)
            cannot = f"cannot do all of this: {why}"
        return json.dumps({"tasks": tasks, "unresolved": p.unresolved, "cannot": cannot})

    def _solve(self, req: SolveRequest) -> str:
        thought, code, _ = solve(req)
        return f"{thought}\n```python\n{code}\n```"


def _selectors(a: Action) -> list[MassSelector]:
    refs = [getattr(a, f, None) for f in ("obj", "base", "ref", "a", "b")]
    return [r for r in refs if isinstance(r, MassSelector)]
